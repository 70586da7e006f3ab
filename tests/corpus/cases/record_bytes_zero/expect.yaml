case: record_bytes_zero
stage: read
file: BAD_L.IMG
reason: RECORD_BYTES
