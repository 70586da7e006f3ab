case: lab_joints_wrong_count
stage: read
file: LAB_L.png
reason: expected 5
