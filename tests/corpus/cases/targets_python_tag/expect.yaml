case: targets_python_tag
stage: targets
file: targets.yaml
reason: targets
