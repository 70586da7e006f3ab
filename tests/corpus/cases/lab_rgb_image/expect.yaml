case: lab_rgb_image
stage: read
file: LAB_L.png
reason: channels
