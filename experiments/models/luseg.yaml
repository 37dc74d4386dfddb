# LuSeg Stage II = the final LuSeg (reference LuSeg_S; docs/methods.md#luseg-stage-ii and #cdfm): RGB + depth
# encoders, bottleneck sum, one decoder over the concatenated skips of both modalities; loss
# Lovász + contrastive_weight * NT-Xent(x1, frozen Stage I RGB layer4). The trainer passes
# teacher_checkpoint (the Stage I run's weights file).
model:
  name: luseg
  encoder_depth: 152
  num_classes: 3
  pretrained: null          # local torchvision ResNet state_dict file; null = random
  logits_bn_relu: true      # reference quirk: BN+ReLU on the logits (docs/methods.md#luseg-stage-i)
  contrast_source: depth    # depth = paper (default); rgb = what the reference code computes (docs/methods.md#cdfm)
  contrastive_weight: 1.0   # λ; 0 = the "RGB+depth without CDFM" ablation row
  temperature: 0.5
  stage2_rgb_init: imagenet # imagenet = reference (same init as Stage I); stage1 = copy the Stage I encoder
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
