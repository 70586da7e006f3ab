case: lab_missing_sidecar
stage: read
file: LAB_L.png
reason: no sidecar
