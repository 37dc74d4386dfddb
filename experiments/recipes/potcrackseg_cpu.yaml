# PotCrackSeg on a CPU budget. Deviations from potcrackseg_reference.yaml:
#   train.*                 AdamW 1e-3 (the reference's 6e-5 is a fine-tuning rate for ImageNet MiT weights;
#                           here the MiT starts from random init), warm-up 30 iterations then poly, batch 8
#   model.lovasz_weight     1 (Lovász beside the main CE)
#   data.depth_mode         inverse
# Pilots (seed 0, LunarSeg-sim 800 frames at 96x128, 2026-12-17, AMD EPYC 2 cores, AVX2 only): E = 256 ->
#   128 (experiments/models/potcrackseg.yaml) 5.5 -> 7.2 img/s per one-thread process; val mIoU 19.6 after 6
#   epochs, 24 epochs: see README (the MiT from random init learns slowest of the CNN/MiT baselines).
train:
  epochs: 6
  batch_size: 8
  optimizer: {name: adamw, lr: 1.0e-3, weight_decay: 1.0e-2, no_decay_norm_bias: true}
  schedule: {name: poly, power: 0.9, warmup_iters: 30, warmup_ratio: 0.01}
  grad_clip: null
  precision: fp32
  channels_last: false
  deterministic: true
eval:
  batch_size: 8
data:
  depth_mode: inverse
  augment: {hflip: 0.5}
model:
  lovasz_weight: 1.0
seed: 0
