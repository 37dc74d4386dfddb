# Default of `nox -s reproduce_tables`, sized so the whole job (data, 20 trainings, bench, tables) finishes
# in about 35 minutes on a 2-core CPU: LunarSeg-sim 600 frames (360 train / 120 validation / 120 test,
# terrain-disjoint) trained at 64x96, ResNet-18 / MiT-B0 / ViT-Ti backbones from random init (no weights
# can be downloaded), 6 epochs, bf16 autocast + channels_last. Numbers are far below the paper's (which
# uses ImageNet weights, 480x640 and 200 + 60 epochs): they rank methods under a tiny budget.
data:
  dataset: lunarseg
  root: data/lunarseg-sim
  size: [64, 96]
  limit: null
  num_workers: 0
train:
  epochs: 6
  batch_size: 4
  precision: bf16
  channels_last: true
