"""The experiment layer: sweep files -> plan -> runs, and the whole pipeline (docs/architecture.md).

`spec` (the sweep file schema), `locks` (the flocks on a dataset being simulated and on a bench file),
`datasets` (dataset descriptions; whether a dataset folder is complete; making a missing simulated one),
`manifest` (the sweep manifest `sweep-<profile>.json`: its schema, reader and writer),
`plan` (items: model × recipe × seed, run ids, Stage I teachers, shards, manifests), `schedule` (the order a sweep
tries its items, coming back to held ones; its progress lines and ETA), `execute` (running items: train,
bench; skip finished, resume, run locks), `parallel` (N one-thread workers over one plan),
`slurm_jobs` (a plan's Slurm job arrays and what each waits for), `slurm_status` (the records a Slurm job leaves,
the queue, `--status`), `slurm_task` (what runs inside a Slurm job: its log, signals and requeue, DDP ranks),
`slurm` (`--launcher slurm`: submitting through submitit), `cli` (`luseg sweep`), `wall_clock` (how long each
`luseg reproduce` took: `reproduce-<profile>.jsonl`, the wall-time line of Table I). `luseg reproduce` (data,
sweeps, tables) sits above this layer and the report, in `luseg/reproduce.py`.
"""
