# Table V (and the runtime column of Table IV): inference latency from `luseg bench` (docs/tables.md#runtime).
# `luseg sweep runtime.yaml --profile P` runs, once per profile,
#   luseg bench --model <models> --profile P --size HxW --batch B --runs N --precision <list> --json FILE
# into <runs-root>/runtime/bench-<P>.json (skipped when that file exists; delete it to measure again).
# The report also reads bench JSON files under reports/bench/ (e.g. GPU rows from experiments/gpu_bench.sh).
# The paper's protocol is batch 1, fp32, forward pass only (docs/tables.md#runtime); latency on a shared machine is
# noisy: compare rows from one file and one device only.
#
# Sweep schema: see the top of experiments/sweeps/main.yaml. Here:
#   models: the model configs to time (the four methods, then the ablation-only networks)
#   bench:  {profile: {size: [H, W], batch, runs, precision: [names]}}
name: runtime
table: runtime
models: [potcrackseg, clft, inconseg, luseg, luseg_rgb, luseg_depth]
bench:
  smoke: {size: [64, 96], batch: 1, runs: 3, precision: [fp32]}
  cpu: {size: [96, 128], batch: 1, runs: 30, precision: [fp32, fast]}
  gpu: {size: [240, 320], batch: 1, runs: 100, precision: [fp32, fast]}
  paper: {size: [480, 640], batch: 1, runs: 50, precision: [fp32, fast]}
