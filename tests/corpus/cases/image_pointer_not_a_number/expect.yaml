case: image_pointer_not_a_number
stage: read
file: BAD_L.IMG
reason: record number
