case: eyes_from_different_vehicles
stage: pair
file: V_L.IMG
reason: no RIGHT eye
