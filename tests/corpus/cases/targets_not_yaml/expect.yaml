case: targets_not_yaml
stage: targets
file: targets.yaml
reason: YAML
