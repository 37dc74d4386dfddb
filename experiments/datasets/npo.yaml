# NPO: the negative/positive obstacle dataset of InconSeg (lab-sun; docs/tables.md#datasets), in the NPO
# layout (left/left<name>.png, depth/depth<name>.png, labels/label<name>.png, split files).
# Not downloadable from the project's machines, so there is no default folder: the npo sweep runs only with
#   luseg sweep experiments/sweeps/npo.yaml --npo-root /path/to/NPO
# NPO frames are 512x288 (W x H); the sizes below keep that aspect and are multiples of 32 (the encoders'
# stride). The class order of the release is unconfirmed: check it before trusting Table III.
#
# Schema: see experiments/datasets/lunarseg_sim.yaml.
name: NPO
release: real
layout: npo
scenes: []
profiles:
  smoke: {root: null, data: {size: [64, 96]}}
  cpu: {root: null, data: {size: [96, 160]}}
  paper: {root: null, data: {size: [288, 512]}}
