case: sample_bits_32
stage: read
file: BAD_L.IMG
reason: SAMPLE_BITS
