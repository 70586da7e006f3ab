case: lines_exceed_file
stage: read
file: BAD_L.IMG
reason: truncated
