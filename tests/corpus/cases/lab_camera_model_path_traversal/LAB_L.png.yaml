camera_model: ../../../../etc/passwd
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
sol: 100
vehicle: MER1
