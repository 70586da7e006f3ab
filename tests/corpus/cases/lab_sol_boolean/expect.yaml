case: lab_sol_boolean
stage: read
file: LAB_L.png
reason: sidecar field sol
