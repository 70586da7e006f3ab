case: joints_infinite
stage: read
file: BAD_L.IMG
reason: not finite
