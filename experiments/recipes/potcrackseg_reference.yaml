# PotCrackSeg as coded (train.py + config.py; docs/methods.md#potcrackseg): AdamW 6e-5, betas (0.9, 0.999),
# weight decay 5e-4 on conv/linear weights and none on norms and biases; per-iteration warm-up over 10 epochs
# then poly 0.9 (lr = base·t/T_w, then base·(1 − t/T)^0.9; warmup_ratio 0 starts the ramp at 0 — the code's
# quirk of a first step at the full base lr is not reproduced); 500 epochs, batch 2, no augmentation
# (the flip/crop list is never applied), RGB /255, depth / per-image max. Iterations per epoch come from the
# real loader (the code hard-codes 1151 for NPO++). Checkpoint selection: best validation mIoU (project rule).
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
  augment: null
seed: 0
