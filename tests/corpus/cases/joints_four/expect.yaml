case: joints_four
stage: read
file: BAD_L.IMG
reason: expected 5
