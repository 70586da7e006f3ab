case: gravity_zero
stage: read
file: BAD_L.IMG
reason: gravity
