# CLFT, improved: the reference recipe (clft_reference.yaml) plus
#   - the project's full augmentation set (flip, scale-crop, brightness/contrast);
#   - data.depth_mode: metric and model.depth_input: xyz — the XYZ image (docs/methods.md#clft) from the camera
#     intrinsics, geometric only with metric depth (with `max` each image would be at its own scale).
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
  depth_mode: metric
  augment: {hflip: 0.5, scale: [0.75, 1.25], crop: true, brightness: 0.2, contrast: 0.2}
model:
  depth_input: xyz
seed: 0
