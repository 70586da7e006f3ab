case: joints_in_degrees
stage: read
file: BAD_L.IMG
reason: not in rad
