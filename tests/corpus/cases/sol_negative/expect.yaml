case: sol_negative
stage: read
file: BAD_L.IMG
reason: out of range
