# Monte-Carlo over generated scenes (pcnmpc.scenes): 100 scenes per platform, with and without the
# perception terms (the baseline loses the markers by construction of the scenes).
#   pcnmpc sweep examples/sweep_random_scenes.yaml --workers 2
# sweep.json holds, per platform and variant, the runs below n_min, the runs reaching 0 markers,
# the longest time below n_min and the median and worst rejection rate and estimation RMSE
# ("monte_carlo"). The test suite runs a lean version (30 scenes per platform, 6 s, perception on).
name: random_scenes
scenes:
  platform: [../models/quadrotor.yaml, ../models/hexarotor_tilted.yaml, ../models/quadrotor_forward.yaml]
  seeds: {start: 0, count: 100}
  # settings: {n_min: 2, size_range: [0.1, 0.3], tilt_max_deg: 60}   # pcnmpc.scenes.SceneSettings
grid:
  controller.perception: [true, false]
workers: 2
