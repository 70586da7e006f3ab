case: image_pointer_before_start
stage: read
file: BAD_L.IMG
reason: before the start
