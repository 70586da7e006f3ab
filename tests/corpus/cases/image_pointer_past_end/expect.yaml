case: image_pointer_past_end
stage: read
file: BAD_L.IMG
reason: truncated
