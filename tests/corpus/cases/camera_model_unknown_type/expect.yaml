case: camera_model_unknown_type
stage: read
file: BAD_L.IMG
reason: GEOMETRIC_CAMERA_MODEL
