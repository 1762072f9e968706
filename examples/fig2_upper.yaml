# Paper Fig. 2 (upper): the quadrotor moves 2 m forward at constant z = 1 m with its down-facing camera.
# Markers on the left of the start are lost along the way before those on the right come into view: at
# z = 1 the camera sees the ground within +-1 m, so the direct path sees a single marker for x in
# (1.2, 1.8). With perception the vehicle climbs to widen its view, then descends once the right-hand
# markers are in view. Baseline: `pcnmpc run examples/fig2_upper.yaml --no-perception`.
name: fig2_upper
platform: ../models/quadrotor.yaml
duration: 9.0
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
