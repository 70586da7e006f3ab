schema: epec-targets/1
vehicle: MER1
targets:
  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB}
  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB}
