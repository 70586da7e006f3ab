case: targets_approach_not_unit
stage: targets
file: targets.yaml
reason: unit vector
