case: joints_four_values
stage: read
file: BAD_L.IMG
reason: expected 5
