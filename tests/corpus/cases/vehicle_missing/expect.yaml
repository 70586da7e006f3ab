case: vehicle_missing
stage: read
file: BAD_L.IMG
reason: INSTRUMENT_HOST_ID
