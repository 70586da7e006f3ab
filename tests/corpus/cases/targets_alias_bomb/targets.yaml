schema: epec-targets/1
vehicle: MER1
targets:
  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o0 [A, A, A, A, A, A, A, A, A]}
  - {id: T2, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o1 [*o0, *o0, *o0, *o0, *o0, *o0, *o0, *o0, *o0]}
  - {id: T3, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o2 [*o1, *o1, *o1, *o1, *o1, *o1, *o1, *o1, *o1]}
  - {id: T4, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o3 [*o2, *o2, *o2, *o2, *o2, *o2, *o2, *o2, *o2]}
  - {id: T5, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o4 [*o3, *o3, *o3, *o3, *o3, *o3, *o3, *o3, *o3]}
  - {id: T6, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o5 [*o4, *o4, *o4, *o4, *o4, *o4, *o4, *o4, *o4]}
  - {id: T7, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o6 [*o5, *o5, *o5, *o5, *o5, *o5, *o5, *o5, *o5]}
  - {id: T8, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o7 [*o6, *o6, *o6, *o6, *o6, *o6, *o6, *o6, *o6]}
  - {id: T9, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o8 [*o7, *o7, *o7, *o7, *o7, *o7, *o7, *o7, *o7]}
  - {id: T10, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,
     observations: &o9 [*o8, *o8, *o8, *o8, *o8, *o8, *o8, *o8, *o8]}
