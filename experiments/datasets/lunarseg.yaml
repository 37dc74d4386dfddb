# LunarSeg: the real release of the LuSeg paper (LESS simulator, 5143 frames at 640x480, scenes HF/HR/LF/LR;
# docs/tables.md#datasets). Not downloadable from the project's machines: a user who has it points a sweep at it
#   luseg sweep experiments/sweeps/main.yaml --dataset lunarseg --data /path/to/LunarSeg --runs-root runs-lunarseg
# (a separate runs root: run ids hash the config, not the data, so one runs root holds one dataset).
#
# Schema: see experiments/datasets/lunarseg_sim.yaml.
name: LunarSeg
release: real
layout: lunarseg
scenes: [LR, LF, HR, HF]
profiles:
  smoke: {root: data/lunarseg}
  cpu: {root: data/lunarseg}
  paper: {root: data/lunarseg}
