case: sample_type_unknown
stage: read
file: BAD_L.IMG
reason: SAMPLE_TYPE
