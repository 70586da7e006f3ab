case: eyes_from_different_vehicles
stage: pair
file: V_L.IMG
reason: 'unpaired: no FRONT_HAZCAM RIGHT image'
