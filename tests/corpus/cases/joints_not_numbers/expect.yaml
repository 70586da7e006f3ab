case: joints_not_numbers
stage: read
file: BAD_L.IMG
reason: not numbers
