# Depth-only ablation network: the Stage I structure on the 1-channel depth encoder (stem = channel
# mean of the RGB stem), Lovász loss, trained like Stage I. The reference's LuSeg_Depth class is never
# used and its decoder is unspecified, so this structure is a project choice (luseg/models/luseg.py).
model:
  name: luseg_depth
  encoder_depth: 152
  num_classes: 3
  pretrained: null
  logits_bn_relu: true
  lovasz_classes: present
  lovasz_per_image: false
  ignore_index: 255
recipes:
  reference: recipes/luseg_stage1_reference.yaml
  improved: recipes/luseg_stage1_improved.yaml
  cpu: recipes/luseg_stage1_cpu.yaml
profiles:
  smoke: {model.encoder_depth: 18}
  cpu: {model.encoder_depth: 18}
  paper: {}
