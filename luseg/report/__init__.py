"""Reports: the paper's Tables I–V rebuilt from run artefacts (DESIGN §3.8, tooling spec §5.3).

Every number comes from files under the runs folder: the confusion counts `eval/test_counts.npz`,
`config.yaml`, `env.json`, `metrics.jsonl` and `luseg bench` JSON files; the paper's own numbers
are shown apart, in a labelled block. Read bottom-up:

- `collect`: finished runs found and grouped into table rows (sweep manifests, or by config);
  per-class, mean and per-scene metrics recomputed from the counts (`RunInfo.metrics`);
- `stats`: mean ± std over seeds, the terrain-bootstrap mIoU interval, the paired CDFM difference;
- `table`: the table model, a pandas DataFrame rendered to Markdown and CSV with fixed formats;
- `header`: each table's header lines (profile, dataset, inputs, seeds, hardware, date, selection);
- `published`: the paper's published numbers and their block;
- `contents`: the five tables, their titles and metric columns;
- `metric_table` (Tables I, III), `per_scene` (II), `ablation` (IV), `bench_rows` + `runtime` (V);
- `build`: all five tables; `figures`: matplotlib figures; `cli`: `luseg report` and `write_report`.
"""
