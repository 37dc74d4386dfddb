# Default of `nox -s reproduce_tables`: sized for a 2-core CPU (issue 6 tunes the numbers).
data:
  dataset: lunarseg
  root: data/lunarseg-sim
  size: [96, 128]
  limit: null
  num_workers: 0
train:
  epochs: 8
  batch_size: 4
  precision: bf16
  channels_last: true
