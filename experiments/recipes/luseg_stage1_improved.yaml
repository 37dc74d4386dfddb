# LuSeg Stage I (and the depth-only ablation) with the documented fixes (docs/methods.md#luseg-improved);
# deviations from recipes/luseg_stage1_reference.yaml, one named switch each:
#   data.augment          on (the reference never applies its augmentation)
#   model.logits_bn_relu  false (the BN+ReLU head keeps logits >= 0 and kills gradients of negative
#                         pre-activations)
# A Stage II `improved` run should use a Stage I teacher trained with this recipe.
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
  augment: {hflip: 0.5, scale: [0.75, 1.25], crop: true, brightness: 0.2, contrast: 0.2}
model:
  logits_bn_relu: false
seed: 0
