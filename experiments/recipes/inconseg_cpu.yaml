# InconSeg on a CPU budget. Deviations from inconseg_reference.yaml:
#   train.*                 AdamW 2e-3 + linear warm-up / exponential decay, batch 8, fp32 (the reference's SGD
#                           0.01 x0.95/epoch never anneals in a few epochs)
#   train.epochs/plateau    a cap of 40 epochs; the run stops once the best validation mIoU of the last 5
#                           epochs beats the best before them by < 0.5 points (not before epoch 10)
#   train.schedule          linear warm-up (30 iterations), then lr x0.9 per epoch: the decay does not depend
#                           on when the run stops, so a run that stops on its plateau is the same whatever the cap
#   train.ema               an average of the weights (decay 0.99, ~100 steps) is validated, drives the plateau
#                           rule and becomes best.pt; the live weights train as without it
#   model.class_weights     [1, 4, 6] in the CE: the inverse square root of LunarSeg-sim's pixel frequencies
#                           (background 91.6 %, crater 5.8 %, rock 2.5 %; `luseg data stats`), so that a rare
#                           class cannot vanish (the 6-epoch LuSeg seed 1 never predicted a rock)
#   model.lovasz_weight     1 (Lovász on the final map beside its CE: plain CE let rocks vanish, IoU 0)
#   model.logits_bn_relu    false;  model.upsample_init icnr;  model.stem_skip_width 16;  model.encoder_width 0.5
#   data.depth_mode         inverse
# Throughput (luseg bench-train, 96x128, batch 8, one thread, 2026-12-17, AMD EPYC AVX2): 2.54 img/s with the
#   reference structure, 12.30 with these switches.
train:
  epochs: 40                # a cap: the plateau rule below ends the run (luseg/training/stopping.py)
  plateau: {window: 5, min_gain: 0.5, min_epochs: 10}
  batch_size: 8
  optimizer: {name: adamw, lr: 2.0e-3, weight_decay: 1.0e-4, no_decay_norm_bias: true}
  schedule: {name: exponential, gamma: 0.9, warmup_iters: 30, warmup_ratio: 0.01}
  grad_clip: null
  ema: {decay: 0.99}        # validate and keep an average of the weights (luseg/training/averaging.py)
  precision: fp32
  channels_last: true
  deterministic: true
eval:
  batch_size: 8
data:
  depth_mode: inverse
  augment: {hflip: 0.5}
model:
  logits_bn_relu: false
  upsample_init: icnr
  stem_skip_width: 16
  encoder_width: 0.5
  lovasz_weight: 1.0
  class_weights: [1.0, 4.0, 6.0]
seed: 0
