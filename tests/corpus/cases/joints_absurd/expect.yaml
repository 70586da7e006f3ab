case: joints_absurd
stage: read
file: BAD_L.IMG
reason: absurd
