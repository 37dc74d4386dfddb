# InconSeg with the documented fixes (docs/methods.md#inconseg-improved); deviations from
# recipes/inconseg_reference.yaml, one named switch each:
#   data.augment          on (the reference builds flip + crop but never applies them)
#   model.logits_bn_relu  false (the last up-block of each decoder ends in BN+ReLU, so the depth logits
#                         and the RGB pre-segmentation are >= 0 and negative pre-activations get no
#                         gradient; the final RGF_1 output is a 1x1 conv either way)
train:
  epochs: 200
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
  augment: {hflip: 0.5, scale: [0.75, 1.25], crop: true, brightness: 0.2, contrast: 0.2}
model:
  logits_bn_relu: false
seed: 0
