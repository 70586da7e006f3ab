case: targets_observation_absolute_path
stage: targets
file: targets.yaml
reason: observations
