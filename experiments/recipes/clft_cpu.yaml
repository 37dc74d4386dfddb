# CLFT on a CPU budget. Deviations from clft_reference.yaml:
#   train.*                 AdamW 1e-3 + warm-up / exponential decay (the reference's Adam 8e-5 x0.99/epoch is a
#                           fine-tuning rate for ImageNet ViT weights; here the ViT starts from random init)
#   train.epochs/plateau    a cap of 40 epochs; the run stops once the best validation mIoU of the last 5
#                           epochs beats the best before them by < 0.5 points (not before epoch 10)
#   train.schedule          linear warm-up over 300 iterations (5 epochs), then lr x0.9 per epoch: the decay does
#                           not depend on when the run stops, so a run that stops on its plateau is the same
#                           whatever the cap. The other cpu recipes warm up for 30 iterations; with 30, CLFT seed 1
#                           (AMD EPYC Zen 5, 2026-12-25) never left the all-background start: validation mIoU 0.0
#                           for 10 epochs, then the plateau rule stopped it. With 300 the same seed reached 3.2 and
#                           11.0 validation mIoU at epochs 2 and 3 (pilot; validation only). A ViT from random init
#                           at AdamW 1e-3 and batch 8 needs the longer ramp.
#                           Full cpu run with 300 (AMD EPYC Zen 3, 2026-12-25): every seed learns, test mIoU
#                           17.25 / 15.75 / 14.54 on 48 test terrains.
#   train.ema               an average of the weights (decay 0.99, ~100 steps) is validated, drives the plateau
#                           rule and becomes best.pt; the live weights train as without it
#   model.lovasz_weight     1 (Lovász beside CLFT's class-weighted CE)
#   data.depth_mode         inverse
# Pilots (seed 0, LunarSeg-sim 800 frames at 96x128, 2026-12-17, AMD EPYC 2 cores, AVX2 only): decoder
#   width 128 -> 64 (experiments/models/clft.yaml) 4.6 -> 7.9 img/s per one-thread process; val mIoU 13.7
#   after 5 of 6 epochs (a ViT-Ti from random init on 480 frames learns slowest of all).
train:
  epochs: 40                # a cap: the plateau rule below ends the run (luseg/training/stopping.py)
  plateau: {window: 5, min_gain: 0.5, min_epochs: 10}
  batch_size: 8
  optimizer: {name: adamw, lr: 1.0e-3, weight_decay: 1.0e-2, no_decay_norm_bias: true}
  schedule: {name: exponential, gamma: 0.9, warmup_iters: 300, warmup_ratio: 0.01}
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
seed: 0
