# The default scenario of `pcnmpc demo`: the paper's Fig. 2 (upper) case, 8 s, geometric camera,
# ESKF in the loop. Figures are written to runs/demo/.
name: demo
platform: ../models/quadrotor.yaml
duration: 8.0
seed: 0
camera_mode: geometric
estimator: eskf
initial: {position: [0.0, 0.0, 1.0], yaw_deg: 0}
markers:
  size: 0.2
  family: tag36h11
  items:
    - {id: 0, position: [-0.2,  0.6, 0.0]}
    - {id: 1, position: [ 0.2,  0.7, 0.0]}
    - {id: 2, position: [ 0.5,  0.5, 0.0]}
    - {id: 3, position: [ 2.5, -0.6, 0.0]}
    - {id: 4, position: [ 2.8, -0.5, 0.0]}
    - {id: 5, position: [ 2.9, -0.75, 0.0]}
reference:
  waypoints:
    - {t: 0.0, position: [0.0, 0.0, 1.0]}
    - {t: 4.0, position: [2.0, 0.0, 1.0]}
controller:
  horizon: 2.0
  nodes: 25
  rate: 100
  perception: true
  min_visible: 2
  max_visible: null
  steepness: 100
  quality_decay: 1.0
  weights:
    position: [10, 10, 10]
    velocity: [1, 1, 1]
    orientation: [1, 1, 1]
    angular_velocity: [0.1, 0.1, 0.1]
    thrust: 0.01
    input: 0.001
    vision: 1.0
estimator_settings:
  max_markers: 16
