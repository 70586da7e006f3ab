case: sample_type_real
stage: read
file: BAD_L.IMG
reason: SAMPLE_TYPE
