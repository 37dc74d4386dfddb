# LuSeg Stage I as coded (train_RGB.py; docs/methods.md#luseg-stage-i): SGD 0.01 / 0.9 / 5e-4, x0.95 per epoch,
# 200 epochs, batch 4, no augmentation, RGB /255, depth / per-image max.
train:
  epochs: 200
  batch_size: 4
  optimizer: {name: sgd, lr: 0.01, momentum: 0.9, weight_decay: 5.0e-4, no_decay_norm_bias: false}
  schedule: {name: exponential, gamma: 0.95}
  grad_clip: null
  precision: fp32
  channels_last: false
  deterministic: true
eval:
  batch_size: 4
data:
  depth_mode: max
  augment: null
seed: 0
