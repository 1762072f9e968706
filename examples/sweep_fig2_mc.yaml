# Monte-Carlo of the paper's Fig. 2 (upper) case: 50 seeds, ESKF and geometric camera.
#   pcnmpc sweep examples/sweep_fig2_mc.yaml
name: fig2_upper_mc
scenario: fig2_upper.yaml
seeds: {start: 0, count: 50}
