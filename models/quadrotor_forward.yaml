# The quadrotor of quadrotor.yaml with a forward-looking camera (FoV pi/2, 4:3 image) at the nose:
# markers on walls ahead instead of the floor below. Same frame, motors and IMU.
name: quadrotor_forward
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
  position: [0.07, 0.0, 0.0]     # at the nose
  look: forward                  # optical axis = body x, image up = body z
  fov_h: 1.5707963267948966      # pi/2
  resolution: [640, 480]
  pixel_noise: 1.0
  rate: 60
imu:
  rate: 500
  gyro_noise: 0.02
  accel_noise: 0.1
