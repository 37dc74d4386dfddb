"""Orchestration under stress: concurrent launches, kills and signals (real processes where it is about them).

`luseg reproduce` runs here on a tiny config folder (LUSEG_EXPERIMENTS): a 12-frame simulated dataset at
32x32 on a small terrain, one sweep of two two-epoch runs of a tiny model, a stand-in bench that takes a
second and logs each call, and no report. A driver script registers the model (spawned workers import it
too) and, where a test needs to know where a process is, holds it at a gate file: the model's forward
waits for LUSEG_TEST_GATE, the simulator's first job for LUSEG_TEST_SIM_GATE.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import TINY_RECIPE, assert_refused
from processes import assert_all_gone, descendants, gated_model_source, lock_pid, stop, wait_until

from luseg.errors import LusegError
from luseg.reproduce import lost_work, reproduce
from luseg.runs import run_threads, write_json
from luseg.sweep.datasets import (
    SIM_DONE,
    SIM_MANIFEST,
    dataset_state,
    ensure_dataset,
    load_dataset,
    made_arguments,
    stale_arguments,
)
from luseg.sweep.parallel import Death

DRIVER = (
    gated_model_source("orch_tiny")
    + """
import json
import sys


def bench(job, path, **_):
    log = Path(os.environ["LUSEG_TEST_BENCH_LOG"])
    done = len(list(Path("runs").glob("main/*/DONE")))  # runs finished when the measurement starts
    with log.open("a") as f:
        f.write(f"{os.getpid()} {done}\\n")
    time.sleep(1.0)
    path.write_text(json.dumps([{"model": "orch", "median_ms": 1.0, "device": "cpu"}]))


def patch():
    import data_tools.sim.pool as pool
    import luseg.sweep.execute as execute
    import luseg.reproduce as reproduce

    reproduce.write_report = lambda runs, reports, profile: []
    execute.run_bench_job = bench
    gate, real = os.environ.get("LUSEG_TEST_SIM_GATE"), pool.run_job

    def gated(job, out, tick=None):
        while gate and not Path(gate).exists():
            time.sleep(0.02)
        return real(job, out, tick=tick)

    pool.run_job = gated


if __name__ == "__main__":
    patch()
    from luseg.cli import main

    sys.exit(main(sys.argv[1:]))
"""
)
TERRAIN = "defaults:\n  terrain: {size: 384, coarse_size: 256}\n  trajectory: {frames_per_terrain: 3}\n"
REPRODUCE = ["reproduce", "--profile", "tiny", "--device", "cpu"]
INTERRUPTED = "interrupted: luseg reproduce stopped at a safe point; rerun the same command to resume"


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(experiments folder, driver script, a ready copy of the simulated dataset)."""
    base = tmp_path_factory.mktemp("orchestration")
    exp = base / "experiments"
    for sub in ("models", "recipes", "profiles", "datasets", "sweeps"):
        (exp / sub).mkdir(parents=True)
    (base / "terrain.yaml").write_text(TERRAIN)
    (exp / "recipes" / "tiny.yaml").write_text(TINY_RECIPE)
    (exp / "models" / "orch.yaml").write_text(
        "model: {name: orch_tiny}\nrecipes: {reference: recipes/tiny.yaml}\n"
    )
    (exp / "profiles" / "tiny.yaml").write_text(
        "data: {dataset: lunarseg, root: nowhere, size: [32, 32], limit: null, num_workers: 0}\n"
    )
    (exp / "datasets" / "sim.yaml").write_text(
        "name: Orch-sim\nrelease: simulated\nlayout: lunarseg\nscenes: [LR, LF, HR, HF]\nprofiles:\n  tiny:\n"
        f"    root: data/sim\n    simulate: {{frames: 12, size: 32x32, seed: 3, workers: 1, config: {base / 'terrain.yaml'}}}\n"
    )
    sweeps = {
        "main": "table: main\ndataset: sim\nseeds: {tiny: [0, 1]}\nruns:\n  - {label: Tiny, model: orch}\n",
        "per_scene": "table: per_scene\nruns_from: main\n",
        "ablation": "table: ablation\nruns_from: main\n",
        "runtime": "table: runtime\nmodels: [orch]\nbench: {tiny: {size: [32, 32], batch: 1, runs: 2}}\n",
    }
    for name, text in sweeps.items():
        (exp / "sweeps" / f"{name}.yaml").write_text(f"name: {name}\n{text}")
    driver = base / "driver.py"
    driver.write_text(textwrap.dedent(DRIVER))
    ready = base / "ready" / "sim"
    assert ensure_dataset(load_dataset("sim", exp), "tiny", ready, print) is not None
    return exp, driver, ready


def start(setup, cwd: Path, args: list[str], name: str, **env: str) -> subprocess.Popen:
    """The driver with `args` in `cwd`; its stdout and stderr go to `<cwd>/<name>.out` / `.err`."""
    exp, driver, _ = setup
    env = {**os.environ, "LUSEG_EXPERIMENTS": str(exp), "OMP_NUM_THREADS": "1",
           "LUSEG_TEST_BENCH_LOG": str(cwd / "bench.log"), **env}  # fmt: skip
    out, err = (cwd / f"{name}.out").open("w"), (cwd / f"{name}.err").open("w")
    # A job started in the background inherits an ignored SIGINT: restore the default for the child.
    reset = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    return subprocess.Popen([sys.executable, str(driver), *args], cwd=cwd, env=env, stdout=out, stderr=err,
                            preexec_fn=reset)  # fmt: skip


def text(cwd: Path, name: str) -> str:
    return (cwd / name).read_text() if (cwd / name).is_file() else ""


def error_lines(cwd: Path, name: str) -> list[str]:
    return [line for line in text(cwd, f"{name}.err").splitlines() if line.strip()]


def cut_short(root: Path) -> None:
    """Make a finished simulated dataset look like a run killed mid-way: no marker, no index, frames missing."""
    (root / SIM_DONE).unlink()
    for index in [*root.glob("*.txt"), root / "scenes.csv"]:
        index.unlink()
    for png in sorted((root / "image").glob("*.png"))[-3:]:
        png.unlink()


# --- A: two `luseg reproduce` in one folder ----------------------------------------------------------


@pytest.mark.slow
def test_a_second_reproduce_waits_for_the_simulation_and_nothing_is_done_twice(setup, tmp_path):
    gate = tmp_path / "sim-gate"
    first = start(setup, tmp_path, [*REPRODUCE, "--jobs", "1"], "first", LUSEG_TEST_SIM_GATE=str(gate))
    second = None
    try:
        # The first holds the dataset's lock (beside the folder) and has written its manifest, not its frames.
        wait_until(lambda: lock_pid(tmp_path / "data" / ".sim.lock") == first.pid
                   and (tmp_path / "data" / "sim" / SIM_MANIFEST).is_file(), [first], "first simulates")  # fmt: skip
        assert dataset_state(tmp_path / "data" / "sim") == "incomplete"
        second = start(setup, tmp_path, [*REPRODUCE, "--jobs", "1"], "second")
        waiting = f"[reproduce] waiting for PID {first.pid}: dataset folder data/sim is in use by it"
        wait_until(lambda: waiting in text(tmp_path, "second.out"), [first, second], "second waits")
        gate.touch()
        assert first.wait(timeout=120) == 0 and second.wait(timeout=120) == 0
    finally:
        stop(first, *([second] if second else []))
    outs = text(tmp_path, "first.out") + text(tmp_path, "second.out")
    assert outs.count("wrote 12 frames to data/sim") == 1  # simulated once
    assert dataset_state(tmp_path / "data" / "sim") == "ready"
    runs = sorted((tmp_path / "runs" / "main").glob("orch-*"))
    assert len(runs) == 2
    for run in runs:  # each run trained once, by one process, never resumed
        env = json.loads((run / "env.json").read_text())
        assert (run / "DONE").is_file() and "resumed" not in env
        assert len((run / "metrics.jsonl").read_text().splitlines()) == 2
        assert run_threads(run) == 1  # OMP_NUM_THREADS=1 in both launches
    # Measured once, and only when no run was training any more (a quiet machine).
    assert [line.split()[1] for line in text(tmp_path, "bench.log").splitlines()] == ["2"]
    assert (tmp_path / "runs" / "runtime" / "bench-tiny.json").is_file()
    assert not list((tmp_path / "runs").rglob("*.partial"))


def test_the_bench_waits_for_the_process_measuring_it(setup, tmp_path):
    exp, _, _ = setup
    runs = tmp_path / "runs"
    bench = runs / "runtime" / "bench-tiny.json"
    # Another process holds the bench file's lock for a moment, then leaves the file measured.
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import fcntl, os, sys, time
        os.makedirs({str(bench.parent)!r}, exist_ok=True)
        fd = os.open({str(bench.parent / '.bench-tiny.lock')!r}, os.O_RDWR | os.O_CREAT)
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, str(os.getpid()).encode())
        print("held", flush=True)
        time.sleep(1.5)
        open({str(bench)!r}, "w").write("[]")
    """)], stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        calls = []
        out = io.StringIO()
        from argparse import Namespace

        from luseg.sweep.cli import run_sweep

        args = Namespace(sweeps=[exp / "sweeps" / "runtime.yaml"], profile="tiny", shard=None, dry_run=False,
                         runs_root=runs, data=None, npo_root=None, dataset=None, overrides=[], device="cpu",
                         experiments=exp)  # fmt: skip
        assert run_sweep(args, out=out, bench=lambda job, path: calls.append(job)) == 0
    finally:
        holder.kill()
        holder.wait()
    lines = out.getvalue().splitlines()
    assert any(line.endswith(f"skipped: in use by PID {holder.pid}; coming back to it") for line in lines), (
        lines
    )
    assert any(f"waiting for PID {holder.pid} (bench file {bench})" in line for line in lines), lines
    assert lines[-2].endswith("done, skipped") and not calls  # measured once, by the other process
    assert not any(": benchmarking" in line for line in lines)


# --- A and B: a dataset is complete or absent --------------------------------------------------------


def test_no_run_trains_on_an_incomplete_dataset_and_reproduce_finishes_it(
    setup, tmp_path, monkeypatch, capsys
):
    exp, _, ready = setup
    monkeypatch.chdir(tmp_path)
    root = tmp_path / "data" / "sim"
    shutil.copytree(ready, root)
    cut_short(root)
    assert dataset_state(root) == "incomplete"
    sweep = ["sweep", str(exp / "sweeps" / "main.yaml"), "--profile", "tiny", "--experiments", str(exp),
             "--device", "cpu"]  # fmt: skip
    assert_refused(capsys, sweep, [([], "dataset folder data/sim (Orch-sim, sweep main) is incomplete (a "
                                        "simulation into it was cut short): run `luseg simulate --out data/sim")])  # fmt: skip
    assert not (tmp_path / "runs").exists()  # refused before anything is written
    # While another process holds the dataset's lock, the error names it.
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import fcntl, os, time
        fd = os.open("data/.sim.lock", os.O_RDWR | os.O_CREAT)
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, str(os.getpid()).encode())
        print("held", flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        assert_refused(
            capsys,
            sweep,
            [([], f"is incomplete: PID {holder.pid} is simulating it; rerun when it has finished")],
        )
        # And a second `luseg simulate` into that folder is refused before it changes anything.
        simulate = ["simulate", "--out", "data/sim", "--frames", "12", "--size", "32x32", "--quiet"]
        assert_refused(
            capsys, simulate, [([], f"error: dataset folder data/sim is in use by PID {holder.pid}")]
        )
        assert dataset_state(root) == "incomplete"
    finally:
        holder.kill()
        holder.wait()
    # What `luseg reproduce` does first: the cut-short folder is finished (same request: resumed).
    said = []
    summary = ensure_dataset(load_dataset("sim", exp), "tiny", "data/sim", said.append)
    assert summary is not None and summary["frames"] == 12 and dataset_state(root) == "ready"
    assert said[-1].endswith("(an earlier simulation into it was cut short: it is finished now)")
    err = capsys.readouterr().err
    assert "resuming data/sim: " in err and "terrains are already written" in err
    for rel in ("image", "depth", "label", "meta"):
        assert sorted(p.read_bytes() for p in (root / rel).iterdir()) == sorted(
            p.read_bytes() for p in (ready / rel).iterdir()
        ), rel  # byte-identical to the uninterrupted run
    assert ensure_dataset(load_dataset("sim", exp), "tiny", "data/sim", said.append) is None  # ready: nothing


def test_a_folder_made_with_other_arguments_is_refused_not_trained_on(setup, tmp_path, monkeypatch, capsys):
    exp, _, ready = setup
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("LUSEG_EXPERIMENTS", str(exp))
    root = tmp_path / "data" / "sim"
    shutil.copytree(ready, root)
    ds = load_dataset("sim", exp)
    record = json.loads((root / SIM_DONE).read_text())
    assert record["arguments"]["frames"] == 12 and stale_arguments(ds, "tiny", "data/sim") == []
    # A folder from before the YAML asked for more frames or extra test terrains: refused in one line.
    record["arguments"].update(frames=10, extra_test_terrains=2)
    (root / SIM_DONE).write_text(json.dumps(record))
    assert stale_arguments(ds, "tiny", "data/sim") == ["frames: made 10, asked 12"]
    with pytest.raises(LusegError) as refused:
        reproduce("tiny", runs_root=tmp_path / "runs", experiments=exp, jobs=1, device="cpu")
    assert str(refused.value).startswith(
        "data/sim holds Orch-sim made with other arguments than experiments/datasets/sim.yaml asks for "
        "the tiny profile (frames: made 10, asked 12): move the folder aside"
    )
    assert not (tmp_path / "runs").exists()  # refused before anything is written
    # A record from before the simulator wrote its arguments is read from its other fields.
    old = {k: v for k, v in record.items() if k != "arguments"}
    (root / SIM_DONE).write_text(json.dumps({**old, "frames": 12}))
    assert stale_arguments(ds, "tiny", "data/sim") == []
    (root / SIM_DONE).write_text(json.dumps({**old, "frames": 12, "size": [48, 32]}))
    assert stale_arguments(ds, "tiny", "data/sim") == ["size: made 32x48, asked 32x32"]
    # One whose frames count the extra test terrains it names: 12 asked + 2 terrains of 3 frames.
    (root / SIM_DONE).write_text(json.dumps({**old, "frames": 18, "extra_test_terrains": 2}))
    assert made_arguments(json.loads((root / SIM_DONE).read_text()))["frames"] == 12
    assert stale_arguments(ds, "tiny", "data/sim") == []


# --- C: names, never paths ---------------------------------------------------------------------------


def test_config_names_that_are_paths_are_refused_in_one_line(setup, tmp_path, capsys):
    exp, _, _ = setup
    runs = tmp_path / "runs"
    for model, where in (("../../x/potcrackseg", "runs[0].model"), ("../models/orch", "runs[0].model")):
        path = tmp_path / "bad.yaml"
        path.write_text(
            f"name: bad\ndataset: sim\nseeds: {{tiny: [0]}}\nruns:\n  - {{label: X, model: {model}}}\n"
        )
        assert_refused(capsys, ["sweep", str(path), "--profile", "tiny", "--experiments", str(exp),
                                "--runs-root", str(runs)],
                       [([], f"bad.yaml: {where} {model!r}: expected a name (letters, digits")])  # fmt: skip
    path.write_text("name: bad\ndataset: ../sim\nseeds: {tiny: [0]}\nruns:\n  - {label: X, model: orch}\n")
    assert_refused(capsys, ["sweep", str(path), "--profile", "tiny", "--experiments", str(exp)],
                   [([], "bad.yaml: dataset '../sim': expected a name")])  # fmt: skip
    assert_refused(capsys, [], [
        (["sweep", "main", "--profile", "../tiny"], "--profile '../tiny': expected a name"),
        (["reproduce", "--profile", "/tmp/x"], "--profile '/tmp/x': expected a name"),
        (["train", "--model", "../models/orch", "--out", str(tmp_path / "r")], "--model '../models/orch'"),
        (["params", ".hidden"], "--model '.hidden': expected a name"),
        # bench's per-model overrides in brackets: the name before them is checked, commas inside are not splits
        (["bench", "--model", "luseg,../x[model.contrastive_weight=0.0]"], "--model '../x': expected a name"),
    ])  # fmt: skip
    assert not runs.exists() and not (tmp_path / "r").exists()
    with pytest.raises(LusegError, match=r"model config '\.\./x': expected a name"):
        from luseg.runs import run_id

        run_id({"model_config": "../x"})


# --- D and F: SIGTERM, dead workers -------------------------------------------------------------------


def _training(cwd: Path, procs: list[subprocess.Popen]) -> list[int]:
    """Wait until both runs of the main sweep are held by two worker processes; their PIDs."""
    locks = lambda: [lock_pid(p) for p in sorted((cwd / "runs" / "main").glob("orch-*/.lock"))]  # noqa: E731
    envs = lambda: len(list((cwd / "runs" / "main").glob("orch-*/env.json")))  # noqa: E731
    wait_until(lambda: len(set(locks()) - {None}) == 2 and envs() == 2, procs, "two workers training")
    return locks()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_signal_to_reproduce_stops_every_worker(setup, tmp_path, sig):
    shutil.copytree(setup[2], tmp_path / "data" / "sim")
    proc = start(setup, tmp_path, [*REPRODUCE, "--jobs", "2"], "rep", LUSEG_TEST_GATE=str(tmp_path / "never"))
    try:
        workers = _training(tmp_path, [proc])
        assert proc.pid not in workers
        children = descendants(proc.pid)
        assert set(workers) <= {c.pid for c in children}
        t0 = time.time()
        proc.send_signal(sig)
        code = proc.wait(timeout=90)
        assert time.time() - t0 < 60
    finally:
        stop(proc)
    assert_all_gone(children)  # SIGKILL too: the workers die with their parent
    if sig == signal.SIGTERM:
        assert code == 130 and error_lines(tmp_path, "rep") == [INTERRUPTED]
        out = text(tmp_path, "rep.out")
        assert out.count(": interrupted") == 2  # each worker stopped its run and said so
        for k in (0, 1):  # and each ended the way Ctrl-C ends a training
            assert "interrupted: in epoch 1/2" in text(tmp_path, f"runs/logs/shard-{k}.log")
    assert not list((tmp_path / "runs" / "main").glob("orch-*/DONE"))


@pytest.mark.slow
def test_a_dead_worker_is_told_and_its_run_is_taken_up(setup, tmp_path):
    shutil.copytree(setup[2], tmp_path / "data" / "sim")
    gate = tmp_path / "gate"
    proc = start(setup, tmp_path, [*REPRODUCE, "--jobs", "2"], "rep", LUSEG_TEST_GATE=str(gate))
    try:
        victim = _training(tmp_path, [proc])[0]
        held = next(
            p.parent for p in (tmp_path / "runs" / "main").glob("orch-*/.lock") if lock_pid(p) == victim
        )
        os.kill(victim, signal.SIGKILL)
        gate.touch()
        code = proc.wait(timeout=120)
    finally:
        stop(proc)
    out = text(tmp_path, "rep.out")
    shard = next(k for k in (0, 1) if f"shard {k} (PID {victim})" in out)
    assert (
        f"[reproduce] shard {shard} (PID {victim}) died (killed by SIGKILL) while training runs/main/{held.name};"
        in out
    )
    assert code == 0 and (held / "DONE").is_file()  # the other process finished it
    assert "leaked" not in text(tmp_path, "rep.err")  # the killed worker held no semaphore
    assert len(text(tmp_path, "bench.log").splitlines()) == 1


def test_lost_work_fails_only_for_a_run_still_unfinished(tmp_path, capsys):
    done, open_ = tmp_path / "a", tmp_path / "b"
    done.mkdir()
    open_.mkdir()
    (done / "DONE").write_text("x")
    assert lost_work([Death(0, 11, -9, done), Death(1, 12, -11, None)]) == 0
    assert lost_work([Death(1, 12, -9, open_)]) == 1
    assert capsys.readouterr().out.strip() == (
        f"[reproduce] {open_}: not finished after shard 1 (PID 12) died (killed by SIGKILL) while training "
        f"{open_}; rerun the same command"
    )


# --- G: the thread count a run used --------------------------------------------------------------------


def test_run_threads_reads_timing_then_env(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    assert run_threads(run) is None
    write_json(run / "env.json", {"threads": 2})
    assert run_threads(run) == 2
    write_json(run / "timing.json", {"threads": 1})
    assert run_threads(run) == 1
    (run / "timing.json").write_text("[")  # torn: the start record still tells
    assert run_threads(run) == 2
    write_json(run / "env.json", ["no", "object"])
    (run / "timing.json").unlink()
    assert run_threads(run) is None
