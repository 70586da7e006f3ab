case: eyes_from_different_sols
stage: pair
file: S_L.IMG
reason: 'unpaired: no FRONT_HAZCAM RIGHT image'
