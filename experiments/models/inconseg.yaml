# InconSeg baseline (lab-sun/InconSeg; docs/methods.md#inconseg): two ResNet encoders, two decoders with
# additive skips, depth->RGB sum at 1/16 and 1/8, Residual-Guided Fusion at 1/4, 1/2 and full size.
model:
  name: inconseg
  encoder_depth: 152
  num_classes: 3
  pretrained: null          # local torchvision ResNet state_dict file; null = random
  logits_bn_relu: true      # reference: the last up-block of each decoder ends in BN+ReLU
  ignore_index: 255
recipes:
  reference: recipes/inconseg_reference.yaml
  improved: recipes/inconseg_improved.yaml
  cpu: recipes/inconseg_cpu.yaml
profiles:
  smoke: {model.encoder_depth: 18}
  cpu: {model.encoder_depth: 18}
  paper: {}
