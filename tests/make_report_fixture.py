"""Write the small fixture runs folder of the report's golden test (tests/test_report.py).

    python tests/make_report_fixture.py              # rewrite tests/fixtures/runs/
    python tests/make_report_fixture.py --expected   # ... and the golden tables tests/fixtures/expected/

The runs are fake but well formed: the confusion counts are drawn from a seeded generator (no training),
and every file is written by the project's own writers (luseg.metrics.SplitCounts.save_npz,
luseg.evaluation.evaluate.summarise, luseg.runs.write_json, sweep-manifest layout of luseg.sweep.sweep). Contents:
- main: the four methods x seeds 0 and 1, plus LuSeg's Stage I teachers (luseg_rgb); CLFT seed 1 is
  started but not finished (no DONE), so the tables must show one CLFT seed and name the missing run;
- ablation: depth only, RGB only (= the teachers, listed by path under ablation/ but stored in main/,
  as a merged shard without links would be), λ = 0, LuSeg (the main run), contrast source rgb;
- per_scene: a manifest naming main's runs; npo: the four methods, seed 0, no scene tags;
- runtime/bench-smoke.json: bench rows (CPU only) for the six model configs.
Regenerate the expected tables only for an intended change of the report, and review the diff.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from luseg.atomic import atomic_write
from luseg.evaluation.evaluate import summarise
from luseg.metrics import SplitCounts
from luseg.runs import Run, run_id, write_json

HERE = Path(__file__).resolve().parent
RUNS = HERE / "fixtures" / "runs"
EXPECTED = HERE / "fixtures" / "expected"
PROFILE = "smoke"
SIZE = [64, 96]
SCENES = ("LR", "LF", "HR", "HF")
# How often each model labels an obstacle pixel right (negative, positive): distinct, plausible rows.
SKILL = {
    "potcrackseg": (0.55, 0.60),
    "clft": (0.45, 0.50),
    "inconseg": (0.62, 0.66),
    "luseg": (0.70, 0.74),
    "luseg_rgb": (0.58, 0.63),
    "luseg_depth": (0.40, 0.52),
    "luseg_l0": (0.66, 0.70),
    "luseg_rgbsrc": (0.68, 0.71),
}
ENV = {
    "cpu_count": 2,
    "device": "cpu",
    "device_name": "x86_64",
    "git_commit": "0000000000000000000000000000000000000000",
    "git_dirty": False,
    "host": "fixture",
    "python": "3.11.0",
    "threads": 2,
    "torch": "2.13.0+cpu",
    "world_size": 1,
}
DATASET = {
    "key": "lunarseg_sim",
    "layout": "lunarseg",
    # the scalar entries of the simulate.json that `luseg simulate` writes (data_tools/sim/simulate.py)
    "meta": {
        "clearance_m": 0.1,
        "dataset": "LunarSeg-sim",
        "frames": 48,
        "seed": 7,
        "size": [96, 64],
        "split": "terrain",
        "split_frames": {"test": 8, "train": 32, "validation": 8},
        "terrains": 4,
    },
    "meta_file": "simulate.json",
    "name": "LunarSeg-sim",
    "release": "simulated",
    "root": "data/lunarseg-smoke",
    "scenes": list(SCENES),
    "simulate": {"frames": 48, "seed": 7, "size": "96x64"},
}


def config(model: str, seed: int, dataset: str = "lunarseg", **model_keys) -> dict:
    root = "data/npo" if dataset == "npo" else DATASET["root"]
    return {
        "data": {"dataset": dataset, "root": root, "size": SIZE, "limit": 8, "depth_mode": "max"},
        "eval": {"batch_size": 2},
        "model": {"name": model, "encoder_depth": 18, "num_classes": 3, **model_keys},
        "model_config": model,
        "profile": PROFILE,
        "recipe": "reference",
        "seed": seed,
        "train": {"epochs": 3, "batch_size": 2, "precision": "fp32"},
    }


def counts(skill_key: str, seed: int, scenes: bool, salt: int) -> SplitCounts:
    """8 test images: per image a 3x3 confusion matrix drawn around the model's skill."""
    rng = np.random.default_rng([salt, seed, sum(map(ord, skill_key))])
    neg_ok, pos_ok = SKILL[skill_key]
    out = SplitCounts(keep_images=True)
    names, tags, mats = [], [], []
    for i in range(8):
        gt = np.array([rng.integers(3000, 4000), rng.integers(150, 400), rng.integers(100, 300)])
        m = np.zeros((3, 3), np.int64)
        rates = [
            0.97,
            np.clip(neg_ok + rng.normal(0, 0.05), 0.05, 0.95),
            np.clip(pos_ok + rng.normal(0, 0.05), 0.05, 0.95),
        ]
        for c in range(3):
            p = np.full(3, (1 - rates[c]) / 2)
            p[c] = rates[c]
            m[c] = rng.multinomial(gt[c], p)
        names.append(f"{i:05d}")
        tags.append(SCENES[i % 4] if scenes else "")
        mats.append(m)
    out.add_images(np.stack(mats), tags, names)
    return out


def write_run(
    folder: Path, cfg: dict, skill_key: str, *, done: bool = True, scenes: bool = True, day: int = 1
) -> str:
    rid = run_id(cfg)
    run = Run(folder / rid)
    run.write_config(cfg)
    write_json(run.env, {**ENV, "argv": ["luseg", "sweep"], "start_time": f"2025-06-0{day}T10:00:00+0000"})
    records = []
    for epoch in (1, 2, 3):
        records.append({
            "epoch": epoch, "iteration": 4 * epoch, "lr": 0.01 * 0.95 ** (epoch - 1), "best": True,
            "loss": {"total": round(1.5 / epoch + 0.01 * cfg["seed"], 6)},
            "val": {"mIoU": round(SKILL[skill_key][0] * epoch / 4 + 0.005 * cfg["seed"], 6)},
            "images": 8, "seconds": {"train": 2.0, "val": 0.5}, "images_per_s": 4.0,
        })  # fmt: skip
    run.write_metrics(records)
    if not done:
        return rid
    c = counts(skill_key, cfg["seed"], scenes, salt=1 if cfg["data"]["dataset"] == "npo" else 0)
    c.save_npz(run.eval_counts("test"))
    meta = {"run_id": rid, "model": cfg["model_config"], "dataset": cfg["data"]["dataset"], "profile": PROFILE,
            "recipe": "reference", "seed": cfg["seed"], "checkpoint": "best", "checkpoint_epoch": 3,
            "selected_on": "validation", "precision": "fp32", "device": "cpu", "world_size": 1}  # fmt: skip
    write_json(run.eval_json("test"), summarise(c, {"split": "test", **meta}))
    write_json(run.timing, {"train_seconds_per_epoch": 2.0, "epochs": 3, "device": "cpu"})
    atomic_write(run.done, f"2025-06-0{day}T10:30:00+0000\n")
    return rid


def manifest(name: str, table: str, rows: list[dict], dataset: dict | None = None, **extra) -> None:
    body = {"schema": "luseg.sweep/1", "sweep": name, "table": table, "profile": PROFILE,
            "file": f"experiments/sweeps/{name}.yaml", "seeds": [0, 1], "rows": rows, **extra}  # fmt: skip
    if dataset is not None:
        body["dataset"] = dataset
    write_json(RUNS / name / f"sweep-{PROFILE}.json", body)


def row(label: str, model: str, seed: int, rid: str, folder: str, **extra) -> dict:
    return {"label": label, "model": model, "recipe": "reference", "seed": seed, "run_id": rid,
            "path": f"{folder}/{rid}", **extra}  # fmt: skip


def make_runs() -> None:
    if RUNS.exists():
        shutil.rmtree(RUNS)
    main_rows, teachers, lusegs = [], {}, {}
    for seed in (0, 1):
        for label, model in (("PotCrackSeg", "potcrackseg"), ("CLFT", "clft"), ("InconSeg", "inconseg")):
            rid = write_run(
                RUNS / "main", config(model, seed), model, done=not (model == "clft" and seed == 1)
            )
            main_rows.append(row(label, model, seed, rid, "main"))
        tid = write_run(RUNS / "main", config("luseg_rgb", seed), "luseg_rgb")
        teacher = f"runs/main/{tid}/checkpoints/best.pt"
        rid = write_run(RUNS / "main", config("luseg", seed, teacher_checkpoint=teacher), "luseg", day=2)
        teachers[seed], lusegs[seed] = tid, rid
        main_rows.append(row("LuSeg", "luseg", seed, rid, "main", teacher=tid))
    manifest("main", "main", main_rows, DATASET)
    manifest("per_scene", "per_scene", main_rows, DATASET, runs_from="main", scenes=list(SCENES))

    ablation_rows = []
    for seed in (0, 1):
        teacher = f"runs/main/{teachers[seed]}/checkpoints/best.pt"
        rid = write_run(RUNS / "ablation", config("luseg_depth", seed), "luseg_depth", day=3)
        ablation_rows.append(row("Depth only", "luseg_depth", seed, rid, "ablation"))
        ablation_rows.append(row("RGB only", "luseg_rgb", seed, teachers[seed], "ablation"))
        cfg = config("luseg", seed, teacher_checkpoint=teacher, contrastive_weight=0.0)
        rid = write_run(RUNS / "ablation", cfg, "luseg_l0", day=3)
        ablation_rows.append(row("RGB+depth, no CDFM (λ = 0)", "luseg", seed, rid, "ablation"))
        ablation_rows.append(row("RGB+depth+CDFM (LuSeg)", "luseg", seed, lusegs[seed], "ablation"))
        cfg = config("luseg", seed, teacher_checkpoint=teacher, contrast_source="rgb")
        rid = write_run(RUNS / "ablation", cfg, "luseg_rgbsrc", day=3)
        ablation_rows.append(
            row("RGB+depth+CDFM, contrast source rgb (reference code)", "luseg", seed, rid, "ablation")
        )
    manifest("ablation", "ablation", ablation_rows, DATASET)

    npo_rows = []
    npo_ds = {"key": "npo", "layout": "npo", "meta": None, "meta_file": None, "name": "NPO", "release": "real",
              "root": "data/npo", "scenes": [], "simulate": None}  # fmt: skip
    for label, model in (("PotCrackSeg", "potcrackseg"), ("CLFT", "clft"), ("InconSeg", "inconseg")):
        rid = write_run(RUNS / "npo", config(model, 0, "npo"), model, scenes=False, day=4)
        npo_rows.append(row(label, model, 0, rid, "npo"))
    tid = write_run(RUNS / "npo", config("luseg_rgb", 0, "npo"), "luseg_rgb", scenes=False, day=4)
    teacher = f"runs/npo/{tid}/checkpoints/best.pt"
    rid = write_run(
        RUNS / "npo", config("luseg", 0, "npo", teacher_checkpoint=teacher), "luseg", scenes=False, day=4
    )
    npo_rows.append(row("LuSeg", "luseg", 0, rid, "npo", teacher=tid))
    manifest("npo", "npo", npo_rows, npo_ds)

    bench = []
    for i, model in enumerate(("potcrackseg", "clft", "inconseg", "luseg", "luseg_rgb", "luseg_depth")):
        for precision, factor in (("fp32", 1.0), ("fast", 0.4)):
            median = round((12.0 + 3.5 * i) * factor, 3)
            bench.append({"model": model, "profile": PROFILE, "size": SIZE, "batch": 1, "precision": precision,
                          "channels_last": precision == "fast", "device": "cpu", "median_ms": median,
                          "p90_ms": round(median * 1.1, 3), "params": 1_000_000 * (i + 3), "gmacs": 0.5 * (i + 1),
                          "hardware": {"device_name": "x86_64", "threads": 2}})  # fmt: skip
    atomic_write(
        RUNS / "runtime" / f"bench-{PROFILE}.json", json.dumps(bench, indent=2, sort_keys=True) + "\n"
    )
    manifest(
        "runtime",
        "runtime",
        [],
        None,
        models=[b["model"] for b in bench[::2]],
        bench_file=f"bench-{PROFILE}.json",
    )


def make_expected() -> None:
    import tempfile

    from luseg.report.cli import write_report

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "reports"
        write_report(RUNS, out, PROFILE, figures=False)
        EXPECTED.mkdir(parents=True, exist_ok=True)
        for path in sorted((out / "tables").iterdir()):
            shutil.copyfile(path, EXPECTED / path.name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--expected", action="store_true", help="also rewrite the golden tables")
    args = parser.parse_args(argv)
    make_runs()
    if args.expected:
        make_expected()
    return 0


if __name__ == "__main__":
    sys.exit(main())
