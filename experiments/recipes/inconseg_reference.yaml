# InconSeg as coded (trainInconSeg_with_RGB_Depth.py; docs/methods.md#inconseg): SGD 0.01 / 0.9 / 5e-4 on
# all parameters (BN and biases included), x0.95 per epoch, 200 epochs, batch 2 (train and eval; the
# decoder's BatchNorm1d needs >= 2), no augmentation, RGB /255, depth / per-image max. Checkpoint
# selection on validation mIoU (project rule, docs/tables.md#checkpoints), not on the test split as the reference.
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
  augment: null
seed: 0
