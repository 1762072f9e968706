# Fixedly tilted hexarotor (as the paper's simulations): propellers on a 0.3 m radius, each tilted by
# 25 deg about its arm, alternately to either side, so that [Gf; Gt] has full rank 6 and the vehicle can
# tilt without translating. Down-facing camera with FoV 2 rad and a 4:3 image.
name: hexarotor_tilted
mass: 1.5                        # kg
inertia: [0.03, 0.03, 0.05]      # kg m^2
drag_coefficient: 0.016          # m
propellers:                      # tilt_azimuth_deg: direction of the tilt in the body xy plane
  - {position: [ 0.3000,  0.0000, 0.0], tilt_deg: 25, tilt_azimuth_deg:   90, spin:  1}
  - {position: [ 0.1500,  0.2598, 0.0], tilt_deg: 25, tilt_azimuth_deg:  -30, spin: -1}
  - {position: [-0.1500,  0.2598, 0.0], tilt_deg: 25, tilt_azimuth_deg:  210, spin:  1}
  - {position: [-0.3000,  0.0000, 0.0], tilt_deg: 25, tilt_azimuth_deg:   90, spin: -1}
  - {position: [-0.1500, -0.2598, 0.0], tilt_deg: 25, tilt_azimuth_deg:  330, spin:  1}
  - {position: [ 0.1500, -0.2598, 0.0], tilt_deg: 25, tilt_azimuth_deg:  210, spin: -1}
thrust:
  min: 0.0                       # N
  max: 8.0                       # N (hover at 2.71 N, 34 %)
  rate_min: -50.0                # N/s
  rate_max: 50.0                 # N/s
motor_time_constant: 0.03        # s
camera:
  position: [0.0, 0.0, -0.06]
  look: down
  fov_h: 2.0                     # rad
  resolution: [640, 480]
  pixel_noise: 1.0
  rate: 60
imu:
  rate: 500
  gyro_noise: 0.02
  accel_noise: 0.1
