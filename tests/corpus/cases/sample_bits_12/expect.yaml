case: sample_bits_12
stage: read
file: BAD_L.IMG
reason: SAMPLE_BITS
