# Example fusion variant (luseg/models/luseg_gated.py): LuSeg with a learned gate at the bottleneck.
# Same keys, recipes and per-profile sizes as luseg.yaml, so the two compare like for like.
model:
  name: luseg_gated
  encoder_depth: 152
  num_classes: 3
  pretrained: null
  logits_bn_relu: true
  contrast_source: depth
  contrastive_weight: 1.0
  temperature: 0.5
  stage2_rgb_init: imagenet
  teacher_checkpoint: null
  lovasz_classes: present
  lovasz_per_image: false
  ignore_index: 255
recipes:
  reference: recipes/luseg_stage2_reference.yaml
  improved: recipes/luseg_improved.yaml
  cpu: recipes/luseg_cpu.yaml
profiles:
  smoke: {model.encoder_depth: 18}
  cpu: {model.encoder_depth: 18}
  paper: {}
