case: camera_model_short_vector
stage: read
file: BAD_L.IMG
reason: GEOMETRIC_CAMERA_MODEL
