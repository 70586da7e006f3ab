case: targets_duplicate_ids
stage: targets
file: targets.yaml
reason: appears twice
