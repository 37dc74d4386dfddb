# LuSeg Stage II with the documented fixes of the reference recipe (docs/methods.md#luseg-improved).
# Each deviation from recipes/luseg_stage2_reference.yaml is one named switch:
#   data.augment          on: the reference builds flip + crop but never applies them; here
#                         flip / zoom-crop act on rgb, depth and label together, photometric on RGB only
#   model.logits_bn_relu  false: the reference's BN+ReLU head makes the logits non-negative, so a
#                         class can never be pushed below 0 and every negative pre-activation gets no
#                         gradient; a plain linear head (transposed conv) is the standard choice
#   train.batch_size      4: the README's command; NT-Xent negatives are the other batch items (docs/methods.md#cdfm),
#                         batch 2 leaves one negative per anchor
train:
  epochs: 60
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
  augment: {hflip: 0.5, scale: [0.75, 1.25], crop: true, brightness: 0.2, contrast: 0.2}
model:
  logits_bn_relu: false
seed: 0
