# The paper's settings (LunarSeg 480x640, ResNet-152 / reference backbones, the recipes' epochs and
# batch sizes). For a GPU; epochs and batch size come from each model's reference recipe.
data:
  dataset: lunarseg
  root: data/lunarseg-sim
  size: [480, 640]
  limit: null
  num_workers: 4
