# PotCrackSeg, improved: the reference recipe (potcrackseg_reference.yaml) plus
#   - augmentation on (the reference builds a flip/crop list and never applies it);
#   - model.rgb_norm: imagenet — the ImageNet mean/std config.py defines but never applies (matters with the
#     ImageNet-pretrained MiT weights);
#   - model.drop_path_quirk: false — upstream SegFormer's linear drop-path rates in stage 2.
train:
  epochs: 500
  batch_size: 2
  optimizer: {name: adamw, lr: 6.0e-5, weight_decay: 5.0e-4, no_decay_norm_bias: true}
  schedule: {name: poly, power: 0.9, warmup_epochs: 10, warmup_ratio: 0.0}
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
  rgb_norm: imagenet
  drop_path_quirk: false
seed: 0
