# LuSeg Stage I (and the depth-only ablation) on a CPU budget. Deviations from luseg_stage1_reference.yaml:
#   train.*                 AdamW 2e-3 + linear warm-up / exponential decay, batch 8, fp32 (no native bf16 assumed)
#   train.epochs/plateau    a cap of 40 epochs; the run stops once the best validation mIoU of the last 5
#                           epochs beats the best before them by < 0.5 points (not before epoch 10)
#   train.schedule          linear warm-up (30 iterations), then lr x0.9 per epoch: the decay does not depend
#                           on when the run stops, so a run that stops on its plateau is the same whatever the cap
#   train.ema               an average of the weights (decay 0.99, ~100 steps) is validated, drives the plateau
#                           rule and becomes best.pt; the live weights train as without it
#   model.class_weights     [1, 4, 6] in the CE: the inverse square root of LunarSeg-sim's pixel frequencies
#                           (background 91.6 %, crater 5.8 %, rock 2.5 %; `luseg data stats`), so that a rare
#                           class cannot vanish (the 6-epoch LuSeg seed 1 never predicted a rock)
#   model.lovasz_weight/ce_weight   Lovász + CE (Lovász alone rewards "rock everywhere" from random init)
#   model.logits_bn_relu    false, model.head_bias true (a linear head that can learn class priors)
#   model.upsample_init     icnr (no checkerboard from the stride-2 transposed convs at init)
#   model.stem_skip_width   16 (the reference's 128 at every depth is wider than ResNet-18's layer1)
#   data.depth_mode         inverse (near field spread over [0.1, 1]; sky = 0)
#   model.encoder_width     0.5 (half-width ResNet-18: a step costs ~1/3)
# Pilots (luseg_rgb, seed 0, LunarSeg-sim 800 frames at 96x128, 2026-12-17, AMD EPYC 2 cores, AVX2 only):
#   full-width ResNet-18 + stem 32, 2 threads: 10 img/s; half width, 1 thread: 20.6 img/s per process;
#   best val mIoU after 6 epochs: AdamW 2e-3 27.5, AdamW 4e-3 26.3 (the old cpu profile: 14.0 test mIoU).
train:
  epochs: 40                # a cap: the plateau rule below ends the run (luseg/training/stopping.py)
  plateau: {window: 5, min_gain: 0.5, min_epochs: 10}
  batch_size: 8
  optimizer: {name: adamw, lr: 2.0e-3, weight_decay: 1.0e-4, no_decay_norm_bias: true}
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
  logits_bn_relu: false
  head_bias: true
  upsample_init: icnr
  stem_skip_width: 16
  encoder_width: 0.5
  lovasz_weight: 1.0
  class_weights: [1.0, 4.0, 6.0]
  ce_weight: 1.0
seed: 0
