# The sweep `nox -s slurm_smoke` runs through a one-node Slurm and through the local launcher: the
# smallest one with a Stage I -> Stage II dependency (LuSeg and the Stage I teacher it trains on), on
# the smoke profile's data. Three epochs instead of the profile's one, so that the job the session
# signals has a checkpoint to resume from.
name: main
table: main
dataset: lunarseg_sim
seeds:
  smoke: [0]
set: {train.epochs: 3}
runs:
  - {label: LuSeg, model: luseg}
