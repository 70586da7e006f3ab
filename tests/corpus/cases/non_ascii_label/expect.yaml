case: non_ascii_label
stage: read
file: BAD_L.IMG
reason: not ASCII
