case: unpaired_left_eye
stage: pair
file: ONLY_L.IMG
reason: no RIGHT eye
