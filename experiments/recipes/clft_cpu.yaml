# CLFT on a CPU budget. Deviations from clft_reference.yaml:
#   train.*                 AdamW 1e-3 + warm-up / poly (the reference's Adam 8e-5 x0.99/epoch is a
#                           fine-tuning rate for ImageNet ViT weights; here the ViT starts from random init)
#   model.lovasz_weight     1 (Lovász beside CLFT's class-weighted CE)
#   data.depth_mode         inverse
train:
  epochs: 6
  batch_size: 8
  optimizer: {name: adamw, lr: 1.0e-3, weight_decay: 1.0e-2, no_decay_norm_bias: true}
  schedule: {name: poly, power: 0.9, warmup_iters: 30, warmup_ratio: 0.01}
  grad_clip: null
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
