# LuSeg Stage II on a CPU budget (its teacher: a luseg_rgb run with luseg_stage1_cpu.yaml). Deviations
# from luseg_stage2_reference.yaml, the same switches as luseg_stage1_cpu.yaml:
#   train.*                 AdamW 2e-3 + linear warm-up / poly decay, batch 8 (NT-Xent: 7 negatives), fp32
#   model.lovasz_weight/ce_weight   Lovász + CE;  model.logits_bn_relu false, model.head_bias true
#   model.upsample_init     icnr;  model.stem_skip_width 16;  model.encoder_width 0.5;  data.depth_mode inverse
# CDFM itself (λ = 1, τ = 0.5, contrast source depth) is the paper's.
# Throughput (luseg bench-train, 96x128, batch 8, one thread, teacher forward included, 2026-12-17, AMD
#   EPYC AVX2): 1.81 img/s with the reference structure, 13.77 with these switches. Result at this budget
#   (reports/tables/ablation.md): λ = 1 is 15.6 mIoU points below λ = 0 (the teachers reach ~22 mIoU).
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
  head_bias: true
  upsample_init: icnr
  stem_skip_width: 16
  encoder_width: 0.5
  lovasz_weight: 1.0
  ce_weight: 1.0
seed: 0
