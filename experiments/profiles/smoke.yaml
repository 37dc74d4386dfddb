# Seconds per run, for CI: tiny images, tiny backbones, one or two epochs on a handful of frames.
data:
  dataset: lunarseg
  root: data/lunarseg-smoke
  size: [64, 96]
  limit: 8
  num_workers: 0
train:
  epochs: 1
  batch_size: 2
  precision: fp32
eval:
  batch_size: 2
