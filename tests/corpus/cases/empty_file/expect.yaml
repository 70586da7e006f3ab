case: empty_file
stage: read
file: BAD_L.IMG
reason: empty
