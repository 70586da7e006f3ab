case: sclk_not_a_number
stage: read
file: BAD_L.IMG
reason: SPACECRAFT_CLOCK_START_COUNT
