case: sol_not_a_number
stage: read
file: BAD_L.IMG
reason: PLANET_DAY_NUMBER
