case: negative_lines
stage: read
file: BAD_L.IMG
reason: not positive
