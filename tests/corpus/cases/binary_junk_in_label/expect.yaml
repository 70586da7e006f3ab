case: binary_junk_in_label
stage: read
file: BAD_L.IMG
reason: binary
