# Paper Fig. 2 (lower): the same motion, but only one marker is visible from the goal (2, 0, 1): the
# next one is 1.4 m ahead. Keeping n_min = 2 markers in view, the quadrotor does not descend to the
# goal but climbs to 1.48 m on the way and holds z = 1.33 m at 9 s, where two are in view. Set
# `min_visible: 1` (live, see examples/live_tuning.py) and it descends towards the goal: 1.07 m
# after 20 s (with w = 2 as well: 1.125 m; the perception cost keeps pulling the camera up).
name: fig2_lower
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
    - {id: 3, position: [ 2.6, -0.5, 0.0]}
    - {id: 4, position: [ 3.4, -0.6, 0.0]}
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
    position: [20, 20, 2]            # climbing is cheaper than leaving the goal in x, y
    velocity: [1, 1, 1]
    orientation: [1, 1, 1]
    angular_velocity: [0.1, 0.1, 0.1]
    thrust: 0.01
    input: 0.001
    vision: 1.0
estimator_settings:
  max_markers: 16
