# One GPU (sized for an H100, not yet run on one): the main + ablation sweeps on LunarSeg-sim at
# 240x320. The models' cpu-sized backbones (ResNet-18 / MiT-B0 / ViT-Ti, random init)
# and the cpu recipes (AdamW, warm-up + exponential decay, Lovász + CE, each run until its validation
# mIoU plateaus) on 2x more frames at 6x the pixels, under bf16 autocast with channels_last.
recipe: cpu
model_profile: cpu   # the backbone sizes of each model YAML's `profiles: {cpu: ...}` block
data:
  dataset: lunarseg
  root: data/lunarseg-sim-240
  size: [240, 320]
  limit: null
  num_workers: 8
train:
  batch_size: 16
  precision: bf16
  channels_last: true
eval:
  batch_size: 32
