case: camera_model_site_frame
stage: read
file: BAD_L.IMG
reason: not ROVER_FRAME
