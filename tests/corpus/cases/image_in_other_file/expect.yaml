case: image_in_other_file
stage: read
file: BAD_L.IMG
reason: another file
