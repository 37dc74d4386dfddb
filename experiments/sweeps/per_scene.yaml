# Table II: the main sweep's runs scored per scene (LR, LF, HR, HF). No runs of its own and no
# retraining: the per-scene confusion matrices are already in each run's eval/test_counts.npz.
#
# Sweep schema: see the top of experiments/sweeps/main.yaml. Here:
#   runs_from: the sweep file (stem, beside this one) whose runs are scored
#   scenes:    the scene tags, in column order
name: per_scene
table: per_scene
runs_from: main
scenes: [LR, LF, HR, HF]
