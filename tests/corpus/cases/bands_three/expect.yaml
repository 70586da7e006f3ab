case: bands_three
stage: read
file: BAD_L.IMG
reason: BANDS
