# Paper Fig. 3: the tilted hexarotor moves 4 m forward at z = 1.5 m. Its down-facing camera (FoV 2 rad,
# 4:3, image height along the body x axis) sees the ground within +-1.75 m along the path at this
# height, so the direct path sees no marker for x in (2.35, 2.55). Being fully actuated, the hexarotor
# pitches to keep markers in view instead of leaving its path, and pitches again at the goal to keep
# the newly detected markers.
name: fig3_hexarotor
platform: ../models/hexarotor_tilted.yaml
duration: 10.0
seed: 0
camera_mode: geometric
estimator: eskf
initial: {position: [0.0, 0.0, 1.5], yaw_deg: 0}
markers:
  size: 0.25
  family: tag36h11
  items:
    - {id: 0, position: [-0.4,  0.8, 0.0]}
    - {id: 1, position: [ 0.0, -0.7, 0.0]}
    - {id: 2, position: [ 0.6,  0.6, 0.0]}
    - {id: 3, position: [ 4.3, -0.8, 0.0]}
    - {id: 4, position: [ 4.8,  0.7, 0.0]}
    - {id: 5, position: [ 5.3, -0.4, 0.0]}
reference:
  waypoints:
    - {t: 0.0, position: [0.0, 0.0, 1.5]}
    - {t: 5.0, position: [4.0, 0.0, 1.5]}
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
    vision: 1.0
estimator_settings:
  max_markers: 16
