# Default of `nox -s reproduce_tables`: LunarSeg-sim simulated at the training size (128x96, no resize),
# small backbones from random init (ResNet-18 / MiT-B0 / ViT-Ti; no weights can be downloaded), each model
# with its CPU-budget recipe `experiments/recipes/<model>_cpu.yaml` (optimiser, schedule, loss switches,
# epochs; each recipe lists how it deviates from the model's reference recipe). Numbers are far below
# the paper's (ImageNet weights, 480x640, 200 + 60 epochs): they compare methods under a CPU budget.
recipe: cpu
data:
  dataset: lunarseg
  root: data/lunarseg-sim
  size: [96, 128]
  limit: null
  num_workers: 0
  cache: true      # decoded frames stay in memory (~35 MB): later epochs skip PNG decoding
