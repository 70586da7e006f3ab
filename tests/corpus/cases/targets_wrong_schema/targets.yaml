schema: epec-targets/99
vehicle: MER1
targets: []
