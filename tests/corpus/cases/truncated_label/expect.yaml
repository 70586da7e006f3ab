case: truncated_label
stage: read
file: BAD_L.IMG
reason: END statement
