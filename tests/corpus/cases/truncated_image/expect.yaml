case: truncated_image
stage: read
file: BAD_L.IMG
reason: truncated
