# Your own fusion variants beside LuSeg (README, "Add a fusion variant"): one row per variant.
# `luseg sweep experiments/sweeps/variants.yaml --profile smoke` trains them (LuSeg's Stage I teacher is
# shared), then `luseg report --runs runs --out reports/variants` or `luseg view runs/variants`.
name: variants
table: ablation
dataset: lunarseg_sim
seeds:
  smoke: [0]
  cpu: [0]
  gpu: [0]
  paper: [0]

runs:
  - {label: LuSeg (sum at the bottleneck), model: luseg}
  - {label: LuSeg + gated bottleneck (example variant), model: luseg_gated}
