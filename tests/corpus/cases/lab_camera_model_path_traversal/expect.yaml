case: lab_camera_model_path_traversal
stage: read
file: LAB_L.png
reason: leaves the downlink folder
