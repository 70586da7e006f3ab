case: targets_id_path_traversal
stage: targets
file: targets.yaml
reason: plain name
