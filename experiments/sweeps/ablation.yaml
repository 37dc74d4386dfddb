# Table IV: modality / CDFM ablation with the runtime column (docs/methods.md#cdfm), plus the
# contrast-source row: the paper contrasts the Stage II *depth* encoder with the frozen Stage I RGB
# encoder (contrast_source: depth, the default); the reference code contrasts the Stage II *RGB* encoder.
#
# Sweep schema: see the top of experiments/sweeps/main.yaml.
# "RGB only" is LuSeg's Stage I network (luseg_rgb) with exactly the config of the teachers, so it is the
# same run as the Stage I teacher of each seed: trained once. "RGB+depth+CDFM" is the main table's LuSeg
# run (same config, same run id): trained once and linked here. CDFM is training-only, so λ = 0 and the
# contrast-source variant have LuSeg's inference network and its runtime.
name: ablation
table: ablation
dataset: lunarseg_sim
seeds:                      # cpu: one seed keeps the default job in budget, except for the λ = 0 row,
  smoke: [0]                # which runs on the main table's three seeds so that "does CDFM help?" is a
  cpu: [0]                  # paired comparison with an error bar (same seeds, same Stage I teachers)
  gpu: [0]
  paper: [0]

runs:
  - {label: Depth only, model: luseg_depth}
  - {label: RGB only, model: luseg_rgb, seeds: {cpu: [0, 1, 2], gpu: [0, 1, 2]}}   # = the Stage I teachers: free
  - {label: "RGB+depth, no CDFM (λ = 0)", model: luseg, set: {model.contrastive_weight: 0.0},
     seeds: {cpu: [0, 1, 2], gpu: [0, 1, 2]}}
  - {label: RGB+depth+CDFM (LuSeg), model: luseg, seeds: {cpu: [0, 1, 2], gpu: [0, 1, 2]}}
  - {label: "RGB+depth+CDFM, contrast source rgb (reference code)", model: luseg, set: {model.contrast_source: rgb}}
