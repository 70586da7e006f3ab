case: targets_nan_position
stage: targets
file: targets.yaml
reason: position_m
