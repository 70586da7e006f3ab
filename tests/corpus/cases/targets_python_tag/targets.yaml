schema: epec-targets/1
vehicle: MER1
targets:
  - !!python/object/apply:os.system ['touch corpus-pwned']
