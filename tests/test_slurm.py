"""The Slurm launcher's pieces that need no cluster: the job graph, the status listing, the one-line
errors, submission through submitit against a stand-in sbatch, the job's signal-to-requeue path and the
DDP variables from Slurm's. `nox -s slurm_smoke` runs the real thing on a one-node Slurm."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from luseg.cli import main
from luseg.config import EXPERIMENTS
from luseg.sweep.plan import build_plan
from luseg.sweep.slurm_jobs import dependency, job_graph
from luseg.sweep.slurm_status import (
    Entry,
    Queued,
    item_status,
    last_line,
    parse_squeue,
    slurm_dir,
    status_lines,
    write_record,
    write_state,
)  # fmt: skip
from luseg.sweep.slurm_task import SlurmTask, ddp_env, first_host

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "tools" / "slurm" / "smoke.yaml"
SWEEPS = EXPERIMENTS / "sweeps"


@pytest.fixture(scope="module")
def plan():
    """main + ablation + runtime on the smoke profile: one teacher shared by three Stage II runs, a bench."""
    return build_plan([SWEEPS / f"{n}.yaml" for n in ("main", "ablation", "runtime")], "smoke")


# --- the job graph -----------------------------------------------------------------------------------


def test_stage_two_waits_for_its_own_teacher_and_the_bench_for_every_training(plan):
    arrays = job_graph(plan, done=set(), live={}, extra=["report-smoke"])
    names = [a.name for a in arrays]
    teacher = next(i for i in plan.items if i.users)
    assert names[0] == "stage 1" and names[1] == f"stage 2 (after {teacher.name})"
    assert names[2:] == ["bench", "report-smoke"]
    stage1, stage2, bench, report = arrays
    assert teacher in stage1.items and all(not i.deps for i in stage1.items)
    assert {i.run_id for i in stage2.items} == set(teacher.users)
    trained = [i.run_id for a in (stage1, stage2) for i in a.items]
    assert sorted(trained) == sorted(i.run_id for i in plan.items if i.kind == "train")
    ids = {rid: f"7_{k}" for k, rid in enumerate(trained)} | {bench.items[0].run_id: "9"}
    assert dependency(stage1, ids) is None
    assert dependency(stage2, ids) == f"afterok:{ids[teacher.run_id]}"
    assert dependency(bench, ids) == "afterany:" + ":".join(ids[r] for r in trained)
    assert dependency(report, ids).endswith(":9") and dependency(report, ids).startswith("afterany:7_0:")


def test_a_rerun_submits_only_what_is_not_done_and_waits_for_live_jobs(plan):
    teacher = next(i for i in plan.items if i.users)
    others = [i.run_id for i in plan.items if i.kind == "train" and i is not teacher and not i.deps]
    arrays = job_graph(plan, done=set(others), live={teacher.run_id: "41_3"}, skip_bench=True)
    assert [a.name for a in arrays] == ["stage 2 (after job 41_3)"]
    assert dependency(arrays[0], {}) == "afterok:41_3"
    # The teacher done: its students need no dependency; everything done: nothing at all.
    arrays = job_graph(plan, done={teacher.run_id, *others}, live={}, skip_bench=True)
    assert [(a.name, dependency(a, {})) for a in arrays] == [("stage 1", None)]
    assert job_graph(plan, done={i.run_id for i in plan.items}, live={}) == []
    # A teacher whose array sbatch refused: the students' dependency cannot be written.
    (_, stage2, *_) = job_graph(plan, done=set(), live={})
    with pytest.raises(KeyError):
        dependency(stage2, {})


# --- the status --------------------------------------------------------------------------------------


def test_squeue_rows_and_the_status_of_each_kind_of_item(tmp_path):
    queue = parse_squeue("12_0|RUNNING|node07|None\n12_1|PENDING||Dependency\n13|COMPLETED|node07|None\n")
    assert queue["12_0"] == Queued("RUNNING", "node07", "None") and queue["12_1"].reason == "Dependency"
    folders = {name: slurm_dir(tmp_path, "main", f"{name}-0123456789") for name in ("a", "b", "c", "d", "e")}
    for name, job in (("a", "12_0"), ("b", "12_1"), ("c", "13"), ("d", "14")):
        folders[name].mkdir(parents=True)
        write_record(folders[name], job, "stage 1")
    (folders["c"] / "13.log").write_text(
        "epoch 1/3 ...\nTraceback (most recent call last):\nValueError: bad\n"
    )
    write_state(folders["d"], "14", "failed", "run folder x is in use by PID 12")
    (folders["d"] / "14.log").write_text("something\n")
    entries = [
        Entry(f"main/{n}-0123456789", f"main: {n.upper()}", 0, f, done=False) for n, f in folders.items()
    ]
    entries.append(Entry("main/z-0123456789", "main: Z", 1, tmp_path / "nowhere", done=True))
    lines, failed = status_lines(entries, queue, tmp_path, "status")
    assert failed == 2
    assert lines[0] == "status: 6 items — 1 done, 1 running, 1 queued, 2 failed, 1 not submitted"
    body = "\n".join(lines[1:])
    assert "running        main/a-0123456789  (main: A, seed 0)  job 12_0 on node07" in body
    assert "queued         main/b-0123456789  (main: B, seed 0)  job 12_1 (Dependency)" in body
    assert f"job 13: ValueError: bad  (log {folders['c'] / '13.log'})" in body
    assert "job 14: run folder x is in use by PID 12" in body  # the job's own line beats the log's
    assert "not submitted  main/e-0123456789" in body and lines[1].startswith("  done ")
    # A job that never ran (a teacher failed, kill-on-invalid-dep): said so, naming no log.
    write_record(folders["e"], "15_2", "stage 2")
    st = item_status(folders["e"], False, {}, tmp_path)
    assert st.state == "failed" and "before it started" in st.detail and st.log is None
    (tmp_path / "bar.log").write_text("step 1\rstep 2\r\n\n")
    assert last_line(tmp_path / "bar.log") == "step 2"


# --- one-line errors and submission ------------------------------------------------------------------


def _tool(bin_dir: Path, name: str, body: str) -> None:
    path = bin_dir / name
    path.write_text("#!/bin/sh\n" + body + "\n")
    path.chmod(path.stat().st_mode | stat.S_IEXEC)


@pytest.fixture
def cluster(tmp_path, monkeypatch):
    """A PATH with stand-ins for sbatch (numbered job ids, its scripts kept), squeue, sinfo and srun."""
    bins = tmp_path / "bin"
    bins.mkdir()
    log = tmp_path / "sbatch.log"
    _tool(bins, "sbatch", f'n=$(($(/bin/cat {tmp_path}/n 2>/dev/null || echo 40) + 1)); echo $n > {tmp_path}/n\n'
                          f'/bin/cat "$1" >> {log}; echo "Submitted batch job $n"')  # fmt: skip
    _tool(bins, "squeue", "exit 0")
    _tool(bins, "sinfo", "echo smoke; echo gpu")
    _tool(bins, "srun", "exit 0")
    monkeypatch.setenv(
        "PATH", str(bins)
    )  # only the stand-ins: a machine with Slurm installed must not leak in
    data = tmp_path / "data"
    data.mkdir()
    (data / "train.txt").write_text("x\n")  # a ready dataset folder is all that submitting checks
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _sweep(*extra: str) -> list[str]:
    return ["sweep", str(SMOKE), "--profile", "smoke", "--runs-root", "runs", "--data", "data", *extra]


def test_no_sbatch_or_an_unknown_partition_is_one_line_and_exit_2(cluster, monkeypatch, capsys):
    assert main(_sweep("--launcher", "slurm", "--partition", "big")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --partition big: no such partition (this cluster has: gpu, smoke)"]
    (cluster / "bin" / "sbatch").unlink()
    assert main(_sweep("--launcher", "slurm")) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("error: --launcher slurm: sbatch is not on PATH")
    assert main(_sweep("--launcher", "slurm", "--slurm-set", "array=0-3")) == 2
    assert "set by the launcher itself" in capsys.readouterr().err


def test_submission_writes_one_record_per_item_and_the_rerun_submits_nothing_live(cluster, capsys):
    args = ("--launcher", "slurm", "--time", "1:30:00", "--max-parallel", "3", "--slurm-set", "account=proj")
    assert main(_sweep(*args)) == 0
    out = capsys.readouterr().out
    assert "stage 1: job 41 (1 job)" in out and "after afterok:41)" in out
    scripts = (cluster / "sbatch.log").read_text()
    assert "#SBATCH --time=90" in scripts and "#SBATCH --account=proj" in scripts
    assert "#SBATCH --dependency=afterok:41" in scripts and "#SBATCH --kill-on-invalid-dep=yes" in scripts
    assert "OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}" in scripts
    records = sorted(
        json.loads(p.read_text())["job_id"] for p in (cluster / "runs").glob("main/*/slurm/job.json")
    )
    assert records == ["41", "42"] and (cluster / "runs" / "main" / "sweep-smoke.json").is_file()
    # squeue now has both: a rerun submits nothing, and --status lists them queued.
    _tool(cluster / "bin", "squeue", 'echo "41|RUNNING|n1|None"; echo "42|PENDING||Dependency"')
    assert main(_sweep("--launcher", "slurm")) == 0
    assert "not submitted again" in capsys.readouterr().out
    assert (cluster / "n").read_text().strip() == "42"  # no third sbatch call
    assert main(_sweep("--status")) == 0
    status = capsys.readouterr().out
    assert "1 running, 1 queued" in status and "job 41 on n1" in status
    # The teacher's job failed: --status says so in one line with its log, and exits 2.
    _tool(cluster / "bin", "squeue", "exit 0")
    teacher = next((cluster / "runs" / "main").glob("luseg_rgb-*/slurm"))
    (teacher / "41.log").write_text("LusegError: the disk is full\n")
    assert main(_sweep("--status")) == 2
    line = next(x for x in capsys.readouterr().out.splitlines() if "luseg_rgb" in x)
    assert "failed" in line and "the disk is full" in line and "41.log" in line


def test_an_sbatch_refusal_names_the_items_and_skips_their_dependents(cluster, capsys):
    _tool(
        cluster / "bin",
        "sbatch",
        'echo "sbatch: error: Batch job submission failed: Invalid account" >&2; exit 1',
    )
    assert main(_sweep("--launcher", "slurm")) == 2
    out = capsys.readouterr().out
    assert "sbatch refused stage 1 (main/luseg_rgb-" in out and "Invalid account" in out
    assert "not submitted (a job it waits for was refused)" in out


def test_reproduce_submits_the_runs_the_bench_and_a_report_after_everything(cluster, capsys):
    (cluster / "data" / "lunarseg-smoke").mkdir()
    (cluster / "data" / "lunarseg-smoke" / "train.txt").write_text("x\n")  # the smoke data, "ready"
    assert main(["reproduce", "--profile", "smoke", "--launcher", "slurm", "--jobs", "2"]) == 2
    assert "--jobs: not with --launcher slurm" in capsys.readouterr().err
    assert main(["reproduce", "--profile", "smoke", "--launcher", "slurm"]) == 0
    out = capsys.readouterr().out
    jobs = [line for line in out.splitlines() if ": job " in line and "[slurm]" in line]
    assert [j.split(": job ")[0].split("] ")[1].split(" (")[0] for j in jobs] == [
        "stage 1", "stage 2", "bench", "report-smoke"
    ]  # fmt: skip
    assert "after afterany:" in jobs[2] and "after afterany:" in jobs[3] and jobs[3].endswith("report-smoke")
    (report,) = (cluster / "runs" / "slurm" / "report-smoke").glob("job.json")
    assert json.loads(report.read_text())["array"] == "report-smoke"


# --- inside the job ----------------------------------------------------------------------------------


def test_a_signal_stops_the_job_at_a_safe_point_then_submitit_requeues_it(tmp_path, monkeypatch):
    monkeypatch.setenv("SLURM_ARRAY_JOB_ID", "50")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "2")
    calls = []

    def stopped_by_usr2():
        print("working", flush=True)
        os.kill(os.getpid(), signal.SIGUSR2)  # what Slurm sends before a time limit
        time.sleep(5)  # the re-sent SIGTERM interrupts this

    previous = signal.signal(signal.SIGUSR2, lambda signum, frame: calls.append(signum))  # submitit's, here
    try:
        task = SlurmTask(str(tmp_path / "slurm"), str(tmp_path), call=stopped_by_usr2)
        with pytest.raises(KeyboardInterrupt):
            task()
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert calls == [signal.SIGUSR2]  # submitit's checkpoint-and-requeue, called once, after the stop
    state = json.loads((tmp_path / "slurm" / "state.json").read_text())
    assert state["job_id"] == "50_2" and state["state"] == "requeued"
    log = (tmp_path / "slurm" / "50_2.log").read_text()
    assert "working" in log and "requeueing this job" in log
    assert task.checkpoint().function is task  # the resubmission is the same task
    done = SlurmTask(str(tmp_path / "slurm"), str(tmp_path), call=lambda: print("ok"))
    assert (
        done() == "finished"
        and json.loads((tmp_path / "slurm" / "state.json").read_text())["state"] == "done"
    )


def test_ddp_variables_from_slurm(monkeypatch):
    env = {"SLURM_NTASKS": "4", "SLURM_PROCID": "3", "SLURM_LOCALID": "1", "SLURM_JOB_NUM_NODES": "2",
           "SLURM_JOB_NODELIST": "gpu[03-04]", "SLURM_JOB_ID": "20077"}  # fmt: skip
    assert ddp_env(env) == {"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2",
                            "MASTER_ADDR": "gpu03", "MASTER_PORT": "20077"}  # fmt: skip
    assert ddp_env({"SLURM_NTASKS": "1"}) == {}
    assert [first_host(x) for x in ("vm", "a,b[1-2]", "gpu[07,09-11],cpu1", "n[5]")] == [
        "vm",
        "a",
        "gpu07",
        "n5",
    ]


RANK = """
import json, os, sys
from luseg.sweep.slurm_task import ddp_env
rank, port = int(sys.argv[1]), sys.argv[2]
os.environ.update(ddp_env({"SLURM_NTASKS": "2", "SLURM_PROCID": str(rank), "SLURM_LOCALID": str(rank),
                           "SLURM_JOB_NODELIST": "localhost", "SLURM_JOB_ID": "1", "MASTER_PORT": port}))
import torch
from luseg import distributed
d = distributed.setup("cpu", timeout_s=60)
t = torch.tensor([float(d.rank + 1)])
torch.distributed.all_reduce(t)
print(json.dumps([d.rank, d.world, float(t)]))
distributed.teardown(d)
"""


def test_two_cpu_tasks_join_one_gloo_process_group_from_slurm_variables():
    """Two tasks of a `--gpus-per-job 2` job, on CPU: the trainer's DDP set-up joins them over gloo."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = str(s.getsockname()[1])
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-c", RANK, str(r), port], stdout=subprocess.PIPE, text=True, env=env)
             for r in (0, 1)]  # fmt: skip
    results = sorted(json.loads(p.communicate(timeout=90)[0].strip().splitlines()[-1]) for p in procs)
    assert results == [[0, 2, 3.0], [1, 2, 3.0]]
