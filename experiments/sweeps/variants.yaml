# Your own fusion variants beside LuSeg (README, "Add a fusion variant"): one row per variant.
# `luseg sweep experiments/sweeps/variants.yaml --profile smoke` trains them (LuSeg's Stage I teacher is
# shared), then `luseg report --runs runs --out reports/variants` or `luseg view runs/variants`.
name: variants
table: variants
dataset: lunarseg_sim
seeds:
  smoke: [0, 1]
  cpu: [0, 1, 2]        # paired with LuSeg by seed: the Δ column has an interval over seeds and terrains
  gpu: [0, 1, 2]
  paper: [0]

runs:
  - {label: LuSeg (sum at the bottleneck), model: luseg}
  - {label: LuSeg + gated bottleneck (example variant), model: luseg_gated}
