case: lab_corrupt_png
stage: read
file: LAB_L.png
reason: not a readable
