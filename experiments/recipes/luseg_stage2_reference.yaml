# LuSeg Stage II as coded (train_TS.py; docs/methods.md#luseg-stage-ii): SGD 0.01 / 0.9 / 5e-4 on all
# parameters, x0.95 per epoch, 60 epochs, batch 2 (the argparse default; the README's command uses 4),
# Lovász + 1.0 * NT-Xent (tau 0.5), no augmentation, RGB /255, depth / per-image max.
train:
  epochs: 60
  batch_size: 2
  optimizer: {name: sgd, lr: 0.01, momentum: 0.9, weight_decay: 5.0e-4, no_decay_norm_bias: false}
  schedule: {name: exponential, gamma: 0.95}
  grad_clip: null
  precision: fp32
  channels_last: false
  deterministic: true
eval:
  batch_size: 2
data:
  depth_mode: max
  augment: null
seed: 0
