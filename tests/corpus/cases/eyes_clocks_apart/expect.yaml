case: eyes_clocks_apart
stage: pair
file: C_L.IMG
reason: no RIGHT eye
