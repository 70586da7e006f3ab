case: targets_wrong_schema
stage: targets
file: targets.yaml
reason: schema
