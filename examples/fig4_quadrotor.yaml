# Paper Fig. 4: a 16 m path (8 m forward, then 8 m to the left) at constant height z = 1 m, with the
# markers placed 1.8 m aside of the path, one per metre; the quadrotor and the tilted hexarotor use the
# same weights. At z = 1 m neither sees the markers from the path (the quadrotor's view reaches 1 m
# aside, the hexarotor's 1.56 m): the quadrotor modulates its (x, y) trajectory to keep two in view,
# the hexarotor tilts instead and tracks its reference better.
name: fig4_quadrotor
platform: ../models/quadrotor.yaml
duration: 26.0
seed: 0
camera_mode: geometric
estimator: eskf
initial: {position: [0.0, 0.0, 1.0], yaw_deg: 0}
markers:
  size: 0.25
  family: tag36h11
  items:
    - {id: 0, position: [-0.30, 0.40, 0.0]}
    - {id: 1, position: [0.30, -0.40, 0.0]}
    - {id: 2, position: [1.00, 1.80, 0.0]}
    - {id: 3, position: [2.00, 1.80, 0.0]}
    - {id: 4, position: [3.00, 1.80, 0.0]}
    - {id: 5, position: [4.00, 1.80, 0.0]}
    - {id: 6, position: [5.00, 1.80, 0.0]}
    - {id: 7, position: [6.00, 1.80, 0.0]}
    - {id: 8, position: [7.00, 1.80, 0.0]}
    - {id: 9, position: [8.00, 1.80, 0.0]}
    - {id: 10, position: [9.80, 1.00, 0.0]}
    - {id: 11, position: [9.80, 2.00, 0.0]}
    - {id: 12, position: [9.80, 3.00, 0.0]}
    - {id: 13, position: [9.80, 4.00, 0.0]}
    - {id: 14, position: [9.80, 5.00, 0.0]}
    - {id: 15, position: [9.80, 6.00, 0.0]}
    - {id: 16, position: [9.80, 7.00, 0.0]}
    - {id: 17, position: [7.60, 8.30, 0.0]}
    - {id: 18, position: [8.40, 7.70, 0.0]}
reference:
  waypoints:
    - {t: 0.0, position: [0.0, 0.0, 1.0]}
    - {t: 11.0, position: [8.0, 0.0, 1.0]}
    - {t: 22.0, position: [8.0, 8.0, 1.0]}
controller:
  horizon: 2.0
  nodes: 25
  rate: 100
  perception: true
  min_visible: 2
  steepness: 100
  quality_decay: 1.0
  weights:
    position: [10, 10, 10]
    velocity: [1, 1, 1]
    orientation: [1, 1, 1]
    angular_velocity: [0.1, 0.1, 0.1]
    thrust: 0.01
    input: 0.001
    vision: 5.0
estimator_settings:
  max_markers: 24
