case: lab_sidecar_not_mapping
stage: read
file: LAB_L.png
reason: mapping
