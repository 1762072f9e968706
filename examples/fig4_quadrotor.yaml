# Paper Fig. 4: a 16 m path (8 m forward, then 8 m to the left) at constant height z = 1 m, with the
# markers placed aside of the path and further aside as the path goes on (0.6 m to 1.8 m), so that
# keeping two of them in view pulls the vehicle away from its reference. The quadrotor (view of +-1 m
# at this height) and the tilted hexarotor (+-1.56 m across, and it can tilt in place) use the same
# weights: the hexarotor tracks its reference better. Two markers near the goal make it reachable.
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
    - {id: 2, position: [0.60, 0.60, 0.0]}
    - {id: 3, position: [1.40, 0.73, 0.0]}
    - {id: 4, position: [2.20, 0.86, 0.0]}
    - {id: 5, position: [3.00, 0.99, 0.0]}
    - {id: 6, position: [3.80, 1.12, 0.0]}
    - {id: 7, position: [4.60, 1.25, 0.0]}
    - {id: 8, position: [5.40, 1.38, 0.0]}
    - {id: 9, position: [6.20, 1.51, 0.0]}
    - {id: 10, position: [7.00, 1.64, 0.0]}
    - {id: 11, position: [7.80, 1.77, 0.0]}
    - {id: 12, position: [8.60, 0.60, 0.0]}
    - {id: 13, position: [8.73, 1.45, 0.0]}
    - {id: 14, position: [8.86, 2.30, 0.0]}
    - {id: 15, position: [8.99, 3.15, 0.0]}
    - {id: 16, position: [9.12, 4.00, 0.0]}
    - {id: 17, position: [9.25, 4.85, 0.0]}
    - {id: 18, position: [9.38, 5.70, 0.0]}
    - {id: 19, position: [9.51, 6.55, 0.0]}
    - {id: 20, position: [9.64, 7.40, 0.0]}
    - {id: 21, position: [8.45, 8.40, 0.0]}
    - {id: 22, position: [8.50, 7.60, 0.0]}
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
    vision: 1.0
estimator_settings:
  max_markers: 24
