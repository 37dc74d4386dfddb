# InconSeg on a CPU budget. Deviations from inconseg_reference.yaml:
#   train.*                 AdamW 2e-3 + linear warm-up / poly decay, batch 8, fp32 (the reference's SGD
#                           0.01 x0.95/epoch never anneals in a few epochs)
#   model.lovasz_weight     1 (Lovász on the final map beside its CE: plain CE let rocks vanish, IoU 0)
#   model.logits_bn_relu    false;  model.upsample_init icnr;  model.stem_skip_width 16;  model.encoder_width 0.5
#   data.depth_mode         inverse
# Throughput (luseg bench-train, 96x128, batch 8, one thread, 2026-12-17, AMD EPYC AVX2): 2.54 img/s with the
#   reference structure, 12.30 with these switches.
train:
  epochs: 6
  batch_size: 8
  optimizer: {name: adamw, lr: 2.0e-3, weight_decay: 1.0e-4, no_decay_norm_bias: true}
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
  logits_bn_relu: false
  upsample_init: icnr
  stem_skip_width: 16
  encoder_width: 0.5
  lovasz_weight: 1.0
seed: 0
