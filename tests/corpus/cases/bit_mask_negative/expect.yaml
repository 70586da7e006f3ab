case: bit_mask_negative
stage: read
file: BAD_L.IMG
reason: SAMPLE_BIT_MASK
