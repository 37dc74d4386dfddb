# Table I: the four methods on the LunarSeg(-sim) test split (docs/tables.md#tables).
#
# Sweep schema (luseg/sweep/spec.py; `luseg sweep FILE --profile P --dry-run` shows the expansion):
#   name:      runs folder <runs-root>/<name>/<run_id>/ (default: the file stem)
#   table:     the report table it feeds: main | per_scene | npo | ablation | runtime
#   dataset:   a file stem in experiments/datasets/ (or {profile: stem})
#   seeds:     {profile: [seed, ...]}: every row runs once per seed
#   recipes:   recipe names (default: the profile's recipe, `cpu` for cpu, else `reference`); a row
#              without `recipe:` runs once per recipe
#   set:       overrides for every run of the file (dotted keys, values as in `luseg train --set`)
#   runs:      the rows: {label: table row name, model: experiments/models/<model>.yaml,
#              recipe: optional, set: optional overrides (a named variant),
#              seeds: optional {profile: [seed, ...]} replacing the file's seeds for this row}
#   runs_from: (instead of runs) another sweep file whose runs this one reads; trains nothing
#   bench:     (instead of runs) `luseg bench` settings per profile, with `models:`
# One run = row x recipe x seed, resolved by luseg.config.resolve(model, profile, recipe, overrides)
# and named by its config hash, so rerunning skips finished runs and resumes started ones. LuSeg's
# Stage I teacher (luseg_rgb) is planned before it and shared by all LuSeg runs of one seed.
#
# Seeds: smoke 1 (CI), cpu 3 (mean ± std and the bootstrap interval), paper 1 (ResNet-152 at 480x640
# for 200 + 60 epochs is GPU-days per run; add seeds here when there is the budget).
name: main
table: main
dataset: lunarseg_sim
seeds:
  smoke: [0]
  cpu: [0, 1, 2]
  gpu: [0, 1, 2]
  paper: [0]

runs:
  - {label: PotCrackSeg, model: potcrackseg}
  - {label: CLFT, model: clft}
  - {label: InconSeg, model: inconseg}
  - {label: LuSeg, model: luseg}
