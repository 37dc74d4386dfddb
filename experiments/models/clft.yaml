# CLFT (Claud1234/CLFT, T-IV 2024), docs/methods.md#clft; code: baselines/clft.py. Run as the paper describes
# (CLFT-as-described): one shared ViT over RGB and a 3-channel depth image. `paper` = CLFT-Base
# (ViT-B/16, hooks 2/5/8/11, 256-channel decoder). smoke/cpu use smaller, NON-paper sizes (documented below).
model:
  name: clft
  variant: base             # ViT-B/16 = CLFT-Base; large = CLFT-Large (hooks 5/11/17/23)
  depth_input: replicate    # replicate | xyz (xyz is geometric only with data.depth_mode: metric)
  fx: 320.0                 # xyz intrinsics, for an image of intrinsics_size (LunarSeg LESS camera),
  fy: 320.0                 # scaled to the input size inside the model
  cx: 320.0
  cy: 240.0
  intrinsics_size: [480, 640]
  depth_mean: null          # per-channel standardisation of the depth image; null = clft.DEPTH_NORMS
                            # (xyz: LunarSeg-sim metric train statistics; set your dataset's)
  depth_std: null
  class_weights: [1.0, 4.0, 10.0]   # CLFT's hand-set background/vehicle/human weights, here bg/negative/positive
  rgb_norm: half            # mean = std = 0.5 (the augreg ViT weights); never CLFT's std = mean
  mode: fusion              # fusion | rgb | depth (single-modality ablations)
  as_coded: false           # true = the public code: only the depth tensor goes through the ViT
  resample_dim: 256
  img_size: 384             # grid of the stored position embedding (24x24, as the 384-pixel checkpoints)
  pretrained: null          # local timm-format ViT state_dict; null = timm's random init
recipes:
  reference: recipes/clft_reference.yaml
  improved: recipes/clft_improved.yaml
  cpu: recipes/clft_cpu.yaml
profiles:
  # Non-paper: ViT-Ti with its first 4 blocks (hooks 0/1/2/3) and a 32-channel decoder (head 16/4), for CI.
  smoke:
    model: {variant: tiny, vit_depth: 4, resample_dim: 32}
  # Non-paper: ViT-Ti (12 blocks, hooks 2/5/8/11) with a 64-channel decoder (head 32/8) instead of 256,
  # so a 2-core CPU trains it at 96x128; batch from the cpu profile (the reference's 24 is for a GPU).
  cpu:
    model: {variant: tiny, resample_dim: 64}
  paper: {}
