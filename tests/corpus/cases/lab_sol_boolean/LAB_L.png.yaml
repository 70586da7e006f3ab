camera_model:
  a:
  - 0.703447
  - -0.005161
  - 0.710729
  c:
  - 0.609331
  - -0.041064
  - -0.233849
  e:
  - 0.001442
  - 0.001522
  - 0.000483
  h:
  - 351.362
  - 452.204
  - 353.494
  linearity: 0.37
  model_type: CAHVORE
  o:
  - 0.704402
  - -0.006062
  - 0.709775
  r:
  - 3.0e-06
  - -0.012015
  - -0.007525
  v:
  - 35.8065
  - -1.75143
  - 682.705
instrument: FRONT_HAZCAM_LEFT
joints_rad:
- 0.0
- -0.6
- 1.2
- 1.0
- 0.0
motion_counter:
- 1
- 2
- 3
sclk: 5000.0
sol: true
vehicle: MER1
