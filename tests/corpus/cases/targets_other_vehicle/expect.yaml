case: targets_other_vehicle
stage: targets
file: targets.yaml
reason: targets are for MER2
