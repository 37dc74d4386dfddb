"""The experiment layer: sweep files -> plan -> runs, and the whole pipeline (docs/architecture.md).

`spec` (the sweep file schema), `locks` (the flocks on a dataset being simulated and on a bench file),
`datasets` (dataset descriptions; whether a dataset folder is complete; making a missing simulated one),
`plan` (items: model × recipe × seed, run ids, Stage I teachers, shards, manifests), `schedule` (the order a sweep
tries its items, coming back to held ones; its progress lines and ETA), `execute` (running items: train,
bench; skip finished, resume, run locks), `parallel` (N one-thread workers over one plan),
`cli` (`luseg sweep`). `luseg reproduce` (data, sweeps, tables) sits above this layer and the report, in `luseg/reproduce.py`.
"""
