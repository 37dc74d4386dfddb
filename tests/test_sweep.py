"""Sweeps (luseg.sweep: spec, plan, execute, cli).

Plan tests expand the project's real sweep files (no training). Execution tests train tiny registered
models for real on a toy LunarSeg-layout dataset in tmp_path: a plain model, a "student" that needs it
as its Stage I teacher (`teacher_model:`), a model whose loss raises, and a student of that one.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from argparse import Namespace
from pathlib import Path

import pytest
from conftest import TINY_RECIPE, TinyRGBD

from luseg.config import EXPERIMENTS, resolve
from luseg.data.toy import write_toy_dataset
from luseg.errors import LusegError
from luseg.models.registry import register_model
from luseg.runs import Run, run_id
from luseg.sweep.cli import format_plan, run_sweep
from luseg.sweep.datasets import generate, load_dataset, simulate_hint
from luseg.sweep.plan import BenchJob, build_plan, parse_shard, select_shard

SWEEPS = EXPERIMENTS / "sweeps"


# --- tiny models -------------------------------------------------------------------------------------


SweepTiny = TinyRGBD


class SweepStudent(SweepTiny):
    """Needs its teacher's weights file, like LuSeg Stage II (checks that the file exists)."""

    def __init__(self, teacher_checkpoint: str | None = None, width: int = 4, num_classes: int = 3) -> None:
        super().__init__(width, num_classes)
        assert teacher_checkpoint is None or Path(teacher_checkpoint).is_file()


class SweepBroken(SweepTiny):
    def loss(self, outputs, batch):
        raise RuntimeError("deliberate failure in loss()")


for _name, _cls in (
    ("sweep_tiny", SweepTiny),
    ("sweep_student", SweepStudent),
    ("sweep_broken", SweepBroken),
):
    try:
        register_model(_name)(_cls)
    except LusegError:  # imported twice under another module name
        pass


def write_experiments(root: Path, data_root: Path) -> Path:
    for sub in ("models", "recipes", "profiles", "datasets", "sweeps"):
        (root / sub).mkdir(parents=True)
    (root / "recipes" / "tiny.yaml").write_text(TINY_RECIPE)
    models = {
        "tiny": "model: {name: sweep_tiny}",
        "student": "teacher_model: tiny\nmodel: {name: sweep_student, teacher_checkpoint: null}",
        "broken": "model: {name: sweep_broken}",
        "student_b": "teacher_model: broken\nmodel: {name: sweep_student, teacher_checkpoint: null}",
    }
    for name, text in models.items():
        (root / "models" / f"{name}.yaml").write_text(f"{text}\nrecipes: {{reference: recipes/tiny.yaml}}\n")
    (root / "profiles" / "tiny.yaml").write_text(
        "data: {dataset: lunarseg, root: nowhere, size: [32, 32], limit: null, num_workers: 0}\n"
    )
    (root / "datasets" / "toy.yaml").write_text(
        "name: Toy-sim\nrelease: simulated\nlayout: lunarseg\nscenes: [LR, LF, HR, HF]\n"
        f"profiles:\n  tiny:\n    root: {data_root}\n    simulate: {{frames: 12, size: 32x32, seed: 3}}\n"
    )
    return root


def write_sweep(experiments: Path, name: str, rows: str, seeds: str = "[0]", extra: str = "") -> Path:
    path = experiments / "sweeps" / f"{name}.yaml"
    path.write_text(
        f"name: {name}\ntable: main\ndataset: toy\nseeds: {{tiny: {seeds}}}\n{extra}runs:\n{rows}"
    )
    return path


ROWS = """  - {label: Tiny, model: tiny}
  - {label: Student, model: student}
  - {label: Broken, model: broken}
  - {label: Student of broken, model: student_b}
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    data = write_toy_dataset(base / "toy", n_train=4, n_val=2, n_test=2, size=(32, 32))
    return write_experiments(base / "experiments", data), data


def sweep_args(paths, experiments, runs, **kw) -> Namespace:
    base = dict(sweeps=[Path(p) for p in paths], profile="tiny", shard=None, dry_run=False, runs_root=runs,
                data=None, npo_root=None, dataset=None, overrides=[], device="cpu", experiments=experiments)  # fmt: skip
    return Namespace(**{**base, **kw})


def sweep(paths, experiments, runs, bench=None, **kw) -> tuple[int, str]:
    out = io.StringIO()
    rc = run_sweep(sweep_args(paths, experiments, runs, **kw), out=out, bench=bench)
    return rc, out.getvalue()


# --- plans of the project's sweep files (no training) ------------------------------------------------


def test_plan_expands_seeds_models_variants_and_orders_teachers_first():
    plan = build_plan([SWEEPS / "main.yaml", SWEEPS / "ablation.yaml"], "cpu")
    items = plan.items
    # main: 3 seeds x (4 methods + 1 Stage I teacher); the cpu ablation adds λ = 0 on the same 3 seeds
    # (paired with the main LuSeg runs) and depth-only and rgb-source at seed 0.
    assert len(items) == 3 * 5 + 3 + 2
    seen = set()
    for item in items:
        assert all(dep in seen for dep in item.deps), f"{item.name} planned before its teacher"
        seen.add(item.run_id)
    lusegs = [i for i in items if i.run_id.startswith("luseg-")]
    assert len(lusegs) == 3 + 3 + 1 and all(len(i.deps) == 1 for i in lusegs)
    # One teacher per seed, shared by the seed's LuSeg and λ = 0 runs (and the contrast-source run at seed
    # 0); each *is* the ablation's "RGB only" row of its seed.
    teachers = [i for i in items if i.users]
    assert len(teachers) == 3 and sorted(len(t.users) for t in teachers) == [2, 2, 3]
    assert [any(r.endswith(": RGB only") for r in t.rows) for t in teachers] == [True, True, True]
    # The ablation's LuSeg row is the main LuSeg run of each seed: one item, linked into ablation/.
    shared = [i for i in items if len(i.rows) == 2 and i.run_id.startswith("luseg-")]
    assert len(shared) == 3 and all(i.folder == "main" and i.links == ["ablation"] for i in shared)
    # Variants change the config and so the id; ids are stable and follow luseg.runs.run_id.
    manifest = {r.label: r for r in plan.manifests["ablation"].entries if r.seed == 0}
    assert len({r.run_id for r in manifest.values()}) == 5
    expected = run_id(resolve("luseg", "cpu", None, {"seed": 0, "model": {"contrastive_weight": 0.0},
                                                            "data": {"dataset": "lunarseg", "root": "elsewhere"}}))  # fmt: skip
    assert manifest["RGB+depth, no CDFM (λ = 0)"].run_id == expected  # data.root is not part of the id
    again = build_plan([SWEEPS / "main.yaml", SWEEPS / "ablation.yaml"], "cpu")
    assert [i.run_id for i in again.items] == [i.run_id for i in items]
    assert {r.seed for r in plan.manifests["main"].entries} == {0, 1, 2}
    assert {r.seed for r in build_plan([SWEEPS / "main.yaml"], "smoke").manifests["main"].entries} == {0}
    changed = build_plan([SWEEPS / "main.yaml"], "cpu", overrides={"train": {"epochs": 1}})
    assert not {i.run_id for i in changed.items} & {i.run_id for i in items}


@pytest.mark.parametrize("profile", ["smoke", "cpu", "paper"])
def test_every_project_sweep_file_expands(profile, tmp_path):
    files = [SWEEPS / f"{n}.yaml" for n in ("main", "per_scene", "ablation", "runtime", "npo")]
    plan = build_plan(files, profile)
    assert [n for n in plan.notes if n.startswith("npo: skipped")]  # no --npo-root
    assert plan.manifests["per_scene"].runs_from == "main"
    assert [r.run_id for r in plan.manifests["per_scene"].entries] == [
        r.run_id for r in plan.manifests["main"].entries
    ]
    job = plan.item(f"bench-{profile}.json").bench
    assert job.models == ("potcrackseg", "clft", "inconseg", "luseg", "luseg_rgb", "luseg_depth")
    assert job.profile == profile and job.batch == 1 and job.precisions[0] == "fp32" and job.device is None
    with_npo = build_plan(files, profile, npo_root=str(tmp_path))
    npo = [i for i in with_npo.items if i.folder == "npo"]
    assert npo and all(
        i.config["data"]["dataset"] == "npo" and i.config["data"]["root"] == str(tmp_path) for i in npo
    )
    assert simulate_hint(plan.roots["main"]["dataset"], profile).startswith("luseg simulate --out data/")
    text = format_plan(plan, tmp_path / "runs")
    assert "new" in text and "per_scene: reuses" in text and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("n", [2, 3, 5])
def test_shards_partition_the_plan_and_carry_their_dependencies(n):
    plan = build_plan([SWEEPS / "main.yaml", SWEEPS / "ablation.yaml"], "cpu")
    owned = [{i.run_id for i, own in select_shard(plan, k, n) if own} for k in range(n)]
    assert set().union(*owned) == {i.run_id for i in plan.items}
    assert sum(len(o) for o in owned) == len(plan.items)  # disjoint
    for k in range(n):
        selected = [i for i, _ in select_shard(plan, k, n)]
        ids = [i.run_id for i in selected]
        assert all(plan.item(i).index % n == k for i in owned[k])
        for item in selected:
            assert all(dep in ids[: ids.index(item.run_id)] for dep in item.deps)
    assert parse_shard("1/3") == (1, 3)
    for bad in ("3/3", "a/b", "1", "-1/2"):
        with pytest.raises(LusegError, match="--shard"):
            parse_shard(bad)


def test_bad_sweep_files_are_one_line_errors(tmp_path, setup):
    experiments, _ = setup
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseeds: {tiny: [0]}\nrunz: []\n")
    with pytest.raises(LusegError, match=r"bad\.yaml: unknown key\(s\) runz"):
        build_plan([bad], "tiny", experiments=experiments)
    bad.write_text("name: x\ndataset: toy\nseeds: {tiny: [0]}\nruns:\n  - {label: A, model: nope}\n")
    with pytest.raises(LusegError, match=r"row 'A'.*no model config"):
        build_plan([bad], "tiny", experiments=experiments)
    bad.write_text("name: x\ndataset: toy\nseeds: {cpu: [0]}\nruns:\n  - {model: tiny}\n")
    with pytest.raises(LusegError, match="no seeds for profile 'tiny'"):
        build_plan([bad], "tiny", experiments=experiments)


# --- running -----------------------------------------------------------------------------------------


def test_sweep_trains_in_order_skips_done_and_continues_past_failures(setup, tmp_path):
    experiments, _ = setup
    path = write_sweep(experiments, "grid", ROWS)
    runs = tmp_path / "runs"
    # Dry run: the plan, nothing written.
    rc, out = sweep([path], experiments, runs, dry_run=True)
    assert rc == 0 and out.count(" new ") == 4 and not runs.exists()
    # Shard 1/2 owns the student (index 1) and trains its missing teacher (index 0) too.
    rc, out = sweep([path], experiments, runs, shard="1/2")
    plan = build_plan([path], "tiny", experiments=experiments)
    tiny, student, broken, student_b = plan.items
    assert rc == 1  # shard 1 also owns student_b, whose teacher (broken, a dependency) fails
    assert Run(runs / tiny.name).is_done() and Run(runs / student.name).is_done()
    assert "[dependency of this shard]" in out
    # The full sweep: done runs are skipped, the failing run is reported, its student is skipped.
    stamp = (runs / tiny.name / "DONE").stat().st_mtime_ns
    rc, out = sweep([path], experiments, runs)
    assert rc == 1
    assert "done, skipped" in out and "FAILED (RuntimeError: deliberate failure in loss())" in out
    assert f"skipped (teacher {broken.run_id} failed)" in out
    assert out.rstrip().endswith(f"  {student_b.name}: skipped: its teacher {broken.run_id} failed")
    assert "2 run(s) failed" in out
    assert (runs / tiny.name / "DONE").stat().st_mtime_ns == stamp  # not retrained
    assert [line for line in out.splitlines() if line.startswith("[1/4]")]  # progress over the whole sweep
    assert "ETA" in out
    # The student was trained with the teacher's best.pt beside it, and the manifest names every row.
    cfg = Run(runs / student.name).read_config()
    assert cfg["model"]["teacher_checkpoint"] == str((runs / tiny.name / "checkpoints" / "best.pt").resolve())
    manifest = json.loads((runs / "grid" / "sweep-tiny.json").read_text())
    assert [r["label"] for r in manifest["rows"]] == ["Tiny", "Student", "Broken", "Student of broken"]
    assert manifest["dataset"]["simulate"] == {"frames": 12, "size": "32x32", "seed": 3}
    rc, out = sweep([path], experiments, runs, dry_run=True)
    # A first attempt that fails before its first checkpoint leaves nothing behind: still new.
    assert out.count(" done ") == 2 and out.count(" partial ") == 0 and out.count(" new ") == 2


def test_interrupted_runs_resume_and_shared_runs_are_linked(setup, tmp_path):
    experiments, _ = setup
    a = write_sweep(experiments, "first", "  - {label: Tiny, model: tiny}\n")
    b = write_sweep(
        experiments, "second", "  - {label: Same tiny, model: tiny}\n  - {label: Student, model: student}\n"
    )
    runs = tmp_path / "runs"
    # train.stop_after_epochs is not part of the run id: the run stops after epoch 1, then resumes.
    rc, out = sweep([a], experiments, runs, overrides=["train.stop_after_epochs=1"])
    (item,) = build_plan([a], "tiny", experiments=experiments).items
    assert rc == 0 and "stopped before DONE" in out and not Run(runs / item.name).is_done()
    rc, out = sweep([a], experiments, runs, dry_run=True)
    assert " partial " in out
    rc, out = sweep([a], experiments, runs)
    assert rc == 0 and Run(runs / item.name).is_done()
    assert [r["epoch"] for r in Run(runs / item.name).read_metrics()] == [1, 2]
    # Another sweep listing the same run links it (no retraining), and its student finds the teacher there.
    rc, out = sweep([b], experiments, runs)
    assert rc == 0 and os.path.islink(runs / "second" / item.run_id)
    assert Run(runs / "second" / item.run_id).is_done()
    student = build_plan([b], "tiny", experiments=experiments).items[-1]
    assert student.deps == (item.run_id,) and Run(runs / student.name).is_done()
    assert sum(1 for _ in runs.glob("*/tiny-*/checkpoints/best.pt")) == 2  # one real folder, one link


def test_missing_data_is_a_clear_error_and_npo_needs_its_root(setup, tmp_path):
    experiments, _ = setup
    path = write_sweep(experiments, "nodata", "  - {label: Tiny, model: tiny}\n")
    with pytest.raises(
        LusegError, match=r"missing: run `luseg simulate --out .*nowhere --frames 12 --size 32x32 --seed 3`"
    ):
        sweep([path], experiments, tmp_path / "runs", data=str(tmp_path / "nowhere"))
    assert not (tmp_path / "runs").exists()
    # What nox reproduce_tables runs before the sweep: one `luseg simulate` line per missing dataset.
    rc, out = sweep(
        [path], experiments, tmp_path / "runs", data=str(tmp_path / "no where"), data_commands=True
    )
    assert (
        rc == 0
        and out == f"luseg simulate --out '{tmp_path / 'no where'}' --frames 12 --size 32x32 --seed 3\n"
    )
    rc, out = sweep([path], experiments, tmp_path / "runs", data_commands=True)
    assert rc == 0 and out == ""  # the toy dataset exists
    (experiments / "datasets" / "toy_npo.yaml").write_text(
        "name: Toy NPO\nrelease: real\nlayout: npo\nprofiles:\n  tiny: {root: null}\n"
    )
    npo = write_sweep(experiments, "npo_toy", "  - {label: Tiny, model: tiny}\n").read_text()
    (experiments / "sweeps" / "npo_toy.yaml").write_text(npo.replace("dataset: toy", "dataset: toy_npo"))
    rc, out = sweep([experiments / "sweeps" / "npo_toy.yaml"], experiments, tmp_path / "runs")
    assert rc == 0 and "skipped: dataset Toy NPO has no folder (pass --npo-root ROOT)" in out
    with pytest.raises(LusegError, match="pass --npo-root ROOT"):
        sweep(
            [experiments / "sweeps" / "npo_toy.yaml"],
            experiments,
            tmp_path / "runs",
            npo_root=str(tmp_path / "x"),
        )


def test_one_runs_folder_holds_one_dataset(setup, tmp_path):
    experiments, data = setup
    path = write_sweep(
        experiments, "guard", "  - {label: Tiny, model: tiny}\n", extra="set: {train.epochs: 1}\n"
    )
    runs = tmp_path / "runs"
    assert sweep([path], experiments, runs)[0] == 0
    other = tmp_path / "copy"
    shutil.copytree(data, other)
    with pytest.raises(LusegError, match="use another --runs-root"):
        sweep([path], experiments, runs, data=str(other))


def test_runtime_sweep_calls_bench_once_per_profile(setup, tmp_path):
    experiments, _ = setup
    path = experiments / "sweeps" / "rt.yaml"
    path.write_text(
        "name: runtime\ntable: runtime\nmodels: [tiny]\n"
        "bench: {tiny: {size: [32, 32], batch: 1, runs: 2, precision: [fp32]}}\n"
    )
    calls = []

    def fake_bench(job, out):
        calls.append(job)
        out.write_text(json.dumps([{"model": "tiny", "median_ms": 1.0, "device": "cpu"}]))

    def no_json(job, out):
        pass

    def broken(job, out):
        out.write_text("[")
        raise RuntimeError("bench exploded")

    runs = tmp_path / "runs"
    rc, _ = sweep([path], experiments, runs, bench=fake_bench)
    assert rc == 0 and (runs / "runtime" / "bench-tiny.json").is_file()
    # The sweep's --device (here cpu) reaches the bench when the settings name none.
    assert calls == [
        BenchJob(("tiny",), "tiny", size=(32, 32), batch=1, runs=2, precisions=("fp32",), device="cpu")
    ]
    rc, out = sweep([path], experiments, runs, bench=fake_bench)
    assert rc == 0 and len(calls) == 1 and "done, skipped" in out
    (runs / "runtime" / "bench-tiny.json").unlink()
    rc, out = sweep([path], experiments, runs, bench=no_json)
    assert rc == 1 and "wrote no JSON" in out and not (runs / "runtime" / "bench-tiny.json").exists()
    rc, out = sweep([path], experiments, runs, bench=broken)
    assert rc == 1 and "FAILED (RuntimeError: bench exploded)" in out
    assert not list((runs / "runtime").glob("*bench-tiny.json*"))  # no torn or temporary file left
    # The real benchmark, called through its Python API, writes the rows the runtime table reads.
    rc, out = sweep([path], experiments, runs)
    rows = json.loads((runs / "runtime" / "bench-tiny.json").read_text())
    assert rc == 0 and [(r["model"], r["precision"], r["size"], r["runs"]) for r in rows] == [
        ("tiny", "fp32", [32, 32], 2)
    ]
    path.write_text("name: runtime\nmodels: [tiny]\nbench: {tiny: {size: [32, 32], batchsize: 1}}\n")
    with pytest.raises(LusegError, match=r"rt\.yaml: bench\.tiny: unknown key\(s\) batchsize"):
        build_plan([path], "tiny", experiments=experiments)


def test_generate_makes_the_missing_simulated_dataset(setup, tmp_path):
    experiments, _ = setup
    toy = load_dataset("toy", experiments)
    root = tmp_path / "made"
    summary = generate(toy, "tiny", root)
    assert summary["frames"] == 12 and (root / "train.txt").is_file() and (root / "simulate.json").is_file()
    names = (root / "train.txt").read_text().split()
    assert names and all((root / "label" / f"{n}.png").is_file() for n in names)
    with pytest.raises(LusegError, match="not a simulated dataset"):
        generate({**toy, "release": "real"}, "tiny", tmp_path / "other")


def test_a_shipped_sweep_is_found_by_name_from_any_folder(tmp_path, monkeypatch, capsys):
    """`luseg sweep main` reads the packaged experiments/sweeps/main.yaml (non-editable installs too)."""
    from luseg.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "main", "per_scene", "--profile", "smoke", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "main: LuSeg" in out and "per_scene: reuses" in out


def test_manifest_reader_and_writer_keep_the_bytes(tmp_path):
    """`luseg.sweep.manifest` owns the schema: reading a manifest and writing it back gives the same file."""
    from luseg.sweep.manifest import Manifest

    fixtures = sorted((Path(__file__).parent / "fixtures" / "runs").glob("*/sweep-*.json"))
    assert fixtures
    for path in fixtures:
        manifest = Manifest.read(path)
        manifest.write(tmp_path / "again.json")
        assert (tmp_path / "again.json").read_bytes() == path.read_bytes(), path
    with pytest.raises(LusegError, match="schema"):
        Manifest.from_json({"schema": "luseg.sweep/9", "sweep": "x"}, "x.json")


def test_eta_counts_what_no_worker_has_finished_over_the_workers():
    from luseg.sweep.plan import Item
    from luseg.sweep.schedule import Progress

    lines: list[str] = []
    item = Item(index=0, kind="train", run_id="a", folder="main", seed=0)
    alone = Progress(lines.append, 9, {"a", "b", "c", "d"}, spent=[60.0, 60.0])
    alone.starting(item, "[3/9] main/a", "training")
    shared = Progress(lines.append, 9, {"a", "b", "c", "d"}, spent=[60.0], workers=2, unfinished=lambda: 2)
    shared.starting(item, "[3/9] main/a", "training")  # two of the four were finished by the other worker
    assert lines[0].endswith("ETA 4m00s)") and lines[1].endswith("ETA 1m00s)")
    assert shared.left == {"b", "c", "d"}
