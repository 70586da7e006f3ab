case: unpaired_left_eye
stage: pair
file: ONLY_L.IMG
reason: 'unpaired: no FRONT_HAZCAM RIGHT image'
