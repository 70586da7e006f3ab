case: targets_observation_path_traversal
stage: targets
file: targets.yaml
reason: observations
