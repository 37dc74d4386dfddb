# Example fusion variant (luseg/models/luseg_gated.py): LuSeg with a learned gate at the bottleneck.
# Everything else (keys, recipes, per-profile sizes) is luseg.yaml's, so the two compare like for like.
extends: luseg
model:
  name: luseg_gated
