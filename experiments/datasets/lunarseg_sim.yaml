# LunarSeg-sim: the project's simulator output (`luseg simulate`, data_tools), in the LunarSeg layout
# (docs/tables.md#datasets). Read by `luseg sweep` (luseg/sweep/datasets.py) and named in every table's header.
#
# Schema of experiments/datasets/*.yaml:
#   name:      the name the tables print
#   release:   simulated (made by data_tools) | real (a published release the user has)
#   layout:    the reader, copied to data.dataset: lunarseg | npo
#   scenes:    scene tags, in table order (the per-scene table's columns)
#   profiles:  per profile (smoke | cpu | gpu | paper):
#     root:      dataset folder (relative to the working folder); `luseg sweep --data ROOT` replaces it
#     data:      optional extra data.* settings for every run (e.g. size); most come from the profile
#     simulate:  (simulated only) the generator's arguments: `luseg simulate --out <root>` followed by
#                `--<key> <value>` for each entry (luseg.sweep.datasets.simulate_hint prints that line);
#                size is HEIGHTxWIDTH like every --size flag (luseg.data.size).
#                Frames are split terrain-disjoint in the paper's 3085:1028:1030 proportions.
# The generator's own record of what it made (seed, frames, size; <root>/meta/dataset.json when the
# simulator writes one) is what the tables print; these arguments are only what was asked for.
name: LunarSeg-sim
release: simulated
layout: lunarseg
scenes: [LR, LF, HR, HF]
profiles:
  smoke:                      # seconds: the smoke profile reads the first 8 names of each split
    root: data/lunarseg-smoke
    simulate: {frames: 48, size: 64x96, seed: 0}
  cpu:                        # the default of nox -s reproduce_tables; frames at the training size (96x128
    root: data/lunarseg-sim   # HxW: no resampling of labels), 16-frame trajectories: 32 train, 12 validation
    simulate: {frames: 800, size: 96x128, seed: 0, frames_per_terrain: 16, extra_test_terrains: 36}
    # terrains, not 9 in all; 36 extra test terrains make 48, not 12 (docs/simulator.md#splits), so the choice
    # of test terrains adds less to the seed-to-seed spread; train and validation are those of the 800 frames.
  gpu:                        # one GPU, ~10 min for main + ablation: twice the cpu frames at 240x320
    root: data/lunarseg-sim-240
    simulate: {frames: 1600, size: 240x320, seed: 0, frames_per_terrain: 16}
  paper:                      # the paper's size (LunarSeg: 5143 frames at 640x480); its own folder, so a
    root: data/lunarseg-sim-640   # cpu-sized dataset is never trained at 480x640
    simulate: {frames: 5143, size: 480x640, seed: 0}
