# Table III: the four methods on NPO (InconSeg's negative/positive obstacle dataset, docs/tables.md#datasets).
# Runs only when `luseg sweep ... --npo-root ROOT` is given (NPO cannot be downloaded from the project's
# machines); without it the sweep is skipped and Table III says how to make the runs.
#
# Sweep schema: see the top of experiments/sweeps/main.yaml. Sizes per profile: experiments/datasets/npo.yaml.
name: npo
table: npo
dataset: npo
seeds:
  smoke: [0]
  cpu: [0, 1, 2]
  gpu: [0, 1, 2]
  paper: [0]

runs:
  - {label: PotCrackSeg, model: potcrackseg}
  - {label: CLFT, model: clft}
  - {label: InconSeg, model: inconseg}
  - {label: LuSeg, model: luseg}
