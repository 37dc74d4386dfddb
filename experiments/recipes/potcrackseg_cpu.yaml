# PotCrackSeg on a CPU budget. Deviations from potcrackseg_reference.yaml:
#   train.*                 AdamW 1e-3 (the reference's 6e-5 is a fine-tuning rate for ImageNet MiT weights;
#                           here the MiT starts from random init), warm-up 30 iterations then exponential decay, batch 8
#   train.epochs/plateau    a cap of 40 epochs; the run stops once the best validation mIoU of the last 5
#                           epochs beats the best before them by < 0.5 points (not before epoch 10)
#   train.schedule          linear warm-up (30 iterations), then lr x0.9 per epoch: the decay does not depend
#                           on when the run stops, so a run that stops on its plateau is the same whatever the cap
#   train.ema               an average of the weights (decay 0.99, ~100 steps) is validated, drives the plateau
#                           rule and becomes best.pt; the live weights train as without it
#   model.class_weights     [1, 4, 6] in the CE: the inverse square root of LunarSeg-sim's pixel frequencies
#                           (background 91.6 %, crater 5.8 %, rock 2.5 %; `luseg data stats`), so that a rare
#                           class cannot vanish (the 6-epoch LuSeg seed 1 never predicted a rock)
#   model.lovasz_weight     1 (Lovász beside the main CE)
#   data.depth_mode         inverse
# Pilots (seed 0, LunarSeg-sim 800 frames at 96x128, 2026-12-17, AMD EPYC 2 cores, AVX2 only): E = 256 ->
#   128 (experiments/models/potcrackseg.yaml) 5.5 -> 7.2 img/s per one-thread process; val mIoU 19.6 after 6
#   epochs, 24 epochs: see README (the MiT from random init learns slowest of the CNN/MiT baselines).
train:
  epochs: 40                # a cap: the plateau rule below ends the run (luseg/training/stopping.py)
  plateau: {window: 5, min_gain: 0.5, min_epochs: 10}
  batch_size: 8
  optimizer: {name: adamw, lr: 1.0e-3, weight_decay: 1.0e-2, no_decay_norm_bias: true}
  schedule: {name: exponential, gamma: 0.9, warmup_iters: 30, warmup_ratio: 0.01}
  grad_clip: null
  ema: {decay: 0.99}        # validate and keep an average of the weights (luseg/training/averaging.py)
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
  class_weights: [1.0, 4.0, 6.0]
seed: 0
