case: frame_contradicts_instrument
stage: read
file: BAD_L.IMG
reason: contradicts
