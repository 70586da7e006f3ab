case: camera_model_missing
stage: read
file: BAD_L.IMG
reason: GEOMETRIC_CAMERA_MODEL
