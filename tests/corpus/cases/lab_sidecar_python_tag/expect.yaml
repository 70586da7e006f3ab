case: lab_sidecar_python_tag
stage: read
file: LAB_L.png
reason: not valid YAML
