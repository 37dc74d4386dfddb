# PotCrackSeg (lab-sun/PotCrackSeg, T-IV 2024), docs/methods.md#potcrackseg; code: baselines/potcrackseg.py.
# `paper` = PotCrackSeg-2B as train.py builds it. smoke/cpu use smaller, NON-paper sizes (documented below).
model:
  name: potcrackseg
  backbone: b2            # MiT-B2 = PotCrackSeg-2B (train.py default); b4 = the released PotCrackSeg-4B
  embed_dim: 512          # All-MLP embedding dim E
  pretrained: null        # local SegFormer ImageNet-1k mit_b2.pth; null = random init
  drop_path_rate: 0.1
  drop_path_quirk: true   # the code's constant stage-2 drop-path rate
  rgb_norm: none          # reference: RGB /255 only (ImageNet normalisation defined, never applied)
  aux_weight: 0.5         # total = 0.5 · L_aux + L_main
  bn_eps: 1.0e-3
  bn_momentum: 0.1
recipes:
  reference: recipes/potcrackseg_reference.yaml
  improved: recipes/potcrackseg_improved.yaml
  cpu: recipes/potcrackseg_cpu.yaml
profiles:
  # Non-paper: MiT "tiny" (widths 16/32/64/128, one block per stage) and E = 32, for CI in seconds;
  # no warm-up (the smoke profile trains one epoch).
  smoke:
    model: {backbone: tiny, embed_dim: 32}
    train: {schedule: {warmup_epochs: 0}}
  # Non-paper: MiT-B0 encoders (the PotCrackSeg-0B widths) with E = 128 instead of 512, so a 2-core CPU
  # trains it at 96x128 (schedule: recipes/potcrackseg_cpu.yaml).
  cpu:
    model: {backbone: b0, embed_dim: 128}
  paper: {}
