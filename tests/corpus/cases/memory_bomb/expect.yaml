case: memory_bomb
stage: read
file: BAD_L.IMG
reason: pixel limit
