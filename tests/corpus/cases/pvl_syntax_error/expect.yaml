case: pvl_syntax_error
stage: read
file: BAD_L.IMG
reason: cannot be parsed
