case: eyes_clocks_apart
stage: pair
file: C_L.IMG
reason: within 1 s of sclk
