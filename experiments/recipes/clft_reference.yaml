# CLFT as coded (tools/trainer.py, config.json; docs/methods.md#clft, run as described there): one Adam over all
# parameters, lr 8e-5, betas (0.9, 0.999), no weight decay; lr·0.99^epoch (set at the start of each epoch);
# no warm-up, no gradient clipping, FP32; up to 400 epochs, batch 24. Class-weighted CE (model.class_weights).
# Augmentation: CLFT's own recipe flips (p 0.5), random-resized-crops (p 0.3) and rotates (p 0.4); the
# project's augmentation set has no rotation or resized crop, so only the horizontal flip is kept here.
# Early stopping (patience 50 on one class's IoU) is not used: checkpoint selection by validation mIoU.
train:
  epochs: 400
  batch_size: 24
  optimizer: {name: adam, lr: 8.0e-5, weight_decay: 0.0, no_decay_norm_bias: false}
  schedule: {name: exponential, gamma: 0.99}
  grad_clip: null
  precision: fp32
  channels_last: false
  deterministic: true
eval:
  batch_size: 24
data:
  depth_mode: max
  augment: {hflip: 0.5}
seed: 0
