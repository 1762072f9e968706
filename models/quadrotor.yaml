# Collinear X quadrotor, about 1 kg, with a down-facing camera of FoV pi/2 and a square image
# (the paper's real platform: a RealSense T265 image rectified to pi/2, aspect ratio 1).
name: quadrotor
mass: 1.0                        # kg
inertia: [0.015, 0.015, 0.027]   # kg m^2
drag_coefficient: 0.016          # m: propeller moment per newton of thrust
propellers:                      # arms of 0.2 m at 45 deg; spin +1 = counter-clockwise about direction
  - {position: [ 0.1414,  0.1414, 0.0], direction: [0, 0, 1], spin: -1}
  - {position: [-0.1414,  0.1414, 0.0], direction: [0, 0, 1], spin:  1}
  - {position: [-0.1414, -0.1414, 0.0], direction: [0, 0, 1], spin: -1}
  - {position: [ 0.1414, -0.1414, 0.0], direction: [0, 0, 1], spin:  1}
thrust:
  min: 0.0                       # N
  max: 6.0                       # N (hover at 2.45 N, 41 %)
  rate_min: -40.0                # N/s
  rate_max: 40.0                 # N/s
motor_time_constant: 0.03        # s
camera:
  position: [0.0, 0.0, -0.05]
  look: down                     # image up = body forward
  fov_h: 1.5707963267948966      # pi/2
  resolution: [480, 480]
  pixel_noise: 1.0
  rate: 60
imu:
  rate: 500
  gyro_noise: 0.02
  accel_noise: 0.1
