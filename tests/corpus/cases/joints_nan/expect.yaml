case: joints_nan
stage: read
file: BAD_L.IMG
reason: not finite
