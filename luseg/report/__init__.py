"""Reports: the paper's Tables I–V rebuilt from run artefacts.

Every number comes from files under the runs folder: the confusion counts `eval/test_counts.npz`,
`config.yaml`, `env.json`, `metrics.jsonl` and `luseg bench` JSON files; the paper's own numbers
are shown apart, in a labelled block. Read bottom-up:

- `collect`: finished runs found and grouped into table rows (sweep manifests, or by config);
  per-class, mean and per-scene metrics recomputed from the counts (`RunInfo.metrics`);
- `stats`: mean ± std over seeds, the terrain-bootstrap mIoU interval, paired differences between rows
  (terrain-only and two-level bootstrap, Student t);
- `table`: the table model, a pandas DataFrame rendered to Markdown and CSV with fixed formats;
- `header`: each table's header lines (profile, dataset, inputs, seeds, hardware, date, selection);
- `contents`: the five tables, their titles and metric columns;
- `training_length`: trained epochs and the plateau gain of each row's runs (metrics.jsonl);
- `published`: the paper's Tables I–V (`paper_tables.yaml`) and their block under each table;
- `deltas`: each row's difference from the reference row (ablation: λ = 0; variants: LuSeg);
- `ordering`: Kendall's τ-b between our ordering of the rows and the paper's;
- `metric_table` (Tables I, III), `per_scene` (II), `ablation` (IV), `bench_rows` + `runtime` (V);
- `build`: all five tables; `figures`: matplotlib figures; `cli`: `luseg report` and `write_report`.
"""
