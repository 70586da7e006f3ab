case: targets_alias_bomb
stage: targets
file: targets.yaml
reason: observations
