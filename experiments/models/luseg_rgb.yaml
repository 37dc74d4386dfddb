# LuSeg Stage I (reference LuSeg_RGB; docs/methods.md#luseg-stage-i): RGB ResNet encoder + five up-blocks with
# concatenated skips, Lovász-Softmax loss. Its checkpoint is the frozen teacher of Stage II (`luseg`).
model:
  name: luseg_rgb
  encoder_depth: 152
  num_classes: 3
  pretrained: null          # local torchvision ResNet state_dict file (e.g. resnet152-*.pth); null = random
  logits_bn_relu: true      # reference quirk: BN+ReLU on the logits (docs/methods.md#luseg-stage-i)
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
