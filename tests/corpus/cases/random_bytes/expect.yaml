case: random_bytes
stage: read
file: BAD_L.IMG
reason: not a PDS3 product
