case: eyes_from_different_sols
stage: pair
file: S_L.IMG
reason: no RIGHT eye
