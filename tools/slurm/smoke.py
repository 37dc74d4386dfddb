"""`nox -s slurm_smoke`: the smoke sweep through a real one-node Slurm, checked against the local launcher.

    python tools/slurm/smoke.py WORKDIR

In WORKDIR (emptied first): a fresh munge key and `slurm.conf` (from `slurm.conf.in` beside this file:
localhost, 2 CPUs, no cgroups, free ports), then munged, slurmctld and slurmd, each started here in the
foreground so that its PID is this script's child. Then, with WORKDIR as the working folder:

1. the smoke data (`luseg sweep --data-commands` says how) and the sweep `smoke.yaml` (a Stage I teacher
   and the LuSeg run that depends on it) through `--launcher local`, and its tables (`luseg report`);
2. the same sweep through `--launcher slurm`; once the Stage II job has written its first checkpoint it
   gets SIGUSR2 (`scancel --signal`, what Slurm sends before a time limit). The job must stop at a safe
   point and be requeued (Restarts=1 in `scontrol show job`); Slurm holds a requeued job for about two
   minutes before it may start again, which the script cuts short (`scontrol update StartTime=now`);
3. the same command again with `--wait`: it must submit nothing (the job is still queued) and wait;
   the resumed job's log must say `resuming … after epoch 1`; `--status` must list every item done;
4. the tables of both launchers must be equal byte for byte; `--partition` of a partition that does not
   exist must fail in one line with exit code 2.

Whatever happens, every job is cancelled and every daemon started here is stopped by its PID (SIGTERM,
then SIGKILL after 10 s). Exit code 0 when every check passed.
"""

from __future__ import annotations

import contextlib
import filecmp
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SWEEP = HERE / "smoke.yaml"
LUSEG = [sys.executable, "-m", "luseg.cli"]
COMMON = ["--profile", "smoke"]
SLURM = ["--launcher", "slurm", "--time", "10", "--cpus-per-job", "1"]
STUDENT = "luseg-"  # the Stage II run's folder prefix (its teacher's is luseg_rgb-)
START = time.monotonic()
DEADLINE = START + 540  # the session must end within 10 minutes, install included


def say(text: str) -> None:
    print(f"[slurm_smoke] {text}", flush=True)


def run(cmd: list[str], *, check: bool = True, **kw) -> subprocess.CompletedProcess:
    say("$ " + " ".join(str(c) for c in cmd).replace(sys.executable + " -m luseg.cli", "luseg"))
    done = subprocess.run(
        cmd, text=True, capture_output=True, timeout=max(10.0, DEADLINE - time.monotonic()), **kw
    )
    print(done.stdout, end="", flush=True)
    if check and done.returncode != 0:
        print(done.stderr[-4000:], file=sys.stderr)
        raise SystemExit(f"[slurm_smoke] FAILED: exit code {done.returncode}: {' '.join(map(str, cmd))}")
    return done


def until(what: str, test, timeout_s: float, every: float = 0.5):
    """Poll `test()` until it returns something true; fail naming `what` after `timeout_s`."""
    end = min(time.monotonic() + timeout_s, DEADLINE)
    while time.monotonic() < end:
        value = test()
        if value:
            return value
        time.sleep(every)
    raise SystemExit(f"[slurm_smoke] FAILED: timed out waiting for {what}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- the cluster -------------------------------------------------------------------------------------


def write_config(work: Path) -> Path:
    for sub in ("munge", "state", "spool", "log"):
        (work / sub).mkdir(parents=True)
    key = work / "munge" / "munge.key"
    key.write_bytes(os.urandom(1024))
    key.chmod(0o600)
    host = socket.gethostname().split(".")[0]
    values = {
        "@DIR@": str(work),
        "@HOST@": host,
        "@CTLD_PORT@": str(free_port()),
        "@SLURMD_PORT@": str(free_port()),
    }
    text = (HERE / "slurm.conf.in").read_text()
    for key_, value in values.items():
        text = text.replace(key_, value)
    conf = work / "slurm.conf"
    conf.write_text(text)
    return conf


def start_daemons(work: Path, procs: list[subprocess.Popen]) -> None:
    """munged, slurmctld, slurmd in the foreground (children of this process, so their PIDs are known)."""
    m = work / "munge"
    log = (work / "log" / "daemons.out").open("a")
    munged = ["munged", "--foreground", "--force", f"--socket={m / 'munge.socket'}", f"--key-file={m / 'munge.key'}",
              f"--pid-file={m / 'munged.pid'}", f"--seed-file={m / 'munged.seed'}", f"--log-file={m / 'munged.log'}"]  # fmt: skip
    host = socket.gethostname().split(".")[0]
    for cmd in (munged, ["slurmctld", "-D", "-c"], ["slurmd", "-D", "-N", host]):
        procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        say(f"started {cmd[0]} (PID {procs[-1].pid})")
        if cmd[0] == "munged":
            until("munged's socket", lambda: (m / "munge.socket").exists(), 20)
    until("the node to be idle", lambda: "idle" in _out(["sinfo", "-h", "-o", "%T"]), 90)
    say("cluster up: " + _out(["sinfo", "-h"]).strip())


def stop_daemons(procs: list[subprocess.Popen]) -> None:
    """Cancel every job, then stop each daemon by its PID, the last started first."""
    with contextlib.suppress(Exception):
        subprocess.run(["scancel", "--me"], timeout=20, capture_output=True)
        until(
            "the queue to drain", lambda: not _out(["squeue", "-h", "-t", "RUNNING,COMPLETING"]).strip(), 20
        )
    for proc in reversed(procs):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        say(f"stopped {proc.args[0]} (PID {proc.pid}, exit code {proc.returncode})")


def _out(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return ""


def job_field(job: str, key: str) -> str:
    """One `Key=Value` of `scontrol show job` ('' when the job is not known)."""
    for word in _out(["scontrol", "show", "job", job]).split():
        if word.startswith(f"{key}="):
            return word.split("=", 1)[1]
    return ""


# --- the checks --------------------------------------------------------------------------------------


def tables(runs: str, out: str) -> Path:
    run([*LUSEG, "report", "--runs", runs, "--out", out, *COMMON, "--timestamp", "2026-01-01"])
    return Path(out) / "tables"


def same_tables(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.iterdir())
    if names != sorted(p.name for p in b.iterdir()):
        raise SystemExit(f"[slurm_smoke] FAILED: {a} and {b} hold different tables")
    _, mismatch, errors = filecmp.cmpfiles(a, b, names, shallow=False)
    if mismatch or errors:
        raise SystemExit(f"[slurm_smoke] FAILED: tables differ between the launchers: {mismatch + errors}")
    say(f"tables byte-identical between --launcher local and --launcher slurm: {', '.join(names)}")


def requeue_one(runs: Path) -> str:
    """Signal the Stage II job after its first checkpoint; check it is requeued; release it now."""
    student = until(
        "the Stage II run folder", lambda: next(runs.glob(f"main/{STUDENT}*/slurm/job.json"), None), 120
    )
    folder = student.parent.parent
    job = json.loads(student.read_text())["job_id"]
    until(
        "the Stage II job's first checkpoint",
        lambda: (folder / "checkpoints" / "last.pt").is_file(),
        240,
        0.2,
    )
    run(["scancel", "--signal=USR2", job])
    until(
        f"job {job} to be requeued",
        lambda: job_field(job, "Restarts") == "1" and job_field(job, "JobState") == "PENDING",
        60,
    )
    say(f"job {job} requeued: JobState=PENDING Reason={job_field(job, 'Reason')} Restarts=1 "
        f"(state.json: {json.loads((folder / 'slurm' / 'state.json').read_text())['line']})")  # fmt: skip
    run(["scontrol", "update", f"JobId={job}", "StartTime=now"])  # skip Slurm's hold of a requeued job
    return job


def main(work: Path) -> None:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    os.environ["SLURM_CONF"] = str(write_config(work))
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"  # the jobs get 1 CPU: same arithmetic
    os.chdir(work)
    procs: list[subprocess.Popen] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(143))  # still stop the daemons (finally)
    try:
        start_daemons(work, procs)
        sweep = [*LUSEG, "sweep", str(SWEEP), *COMMON]
        for line in run([*sweep, "--data-commands"]).stdout.splitlines():
            run([*LUSEG, *line.split()[1:]])  # `luseg simulate …`
        run([*sweep, "--runs-root", "runs-local"])
        local = tables("runs-local", "reports-local")
        run([*sweep, "--runs-root", "runs-slurm", *SLURM])
        job = requeue_one(Path("runs-slurm"))
        again = run([*sweep, "--runs-root", "runs-slurm", *SLURM, "--wait"])
        if "not submitted again" not in again.stdout:
            raise SystemExit("[slurm_smoke] FAILED: the rerun did not leave the queued job alone")
        log = next(Path("runs-slurm/main").glob(f"{STUDENT}*/slurm/{job}.log")).read_text()
        lines = log.replace("\r", "\n").splitlines()
        stopped = [line for line in lines if line.startswith("[slurm] interrupted")]
        resumed = [line for line in lines if line.startswith("resuming ")]
        if not stopped or not resumed:
            raise SystemExit(f"[slurm_smoke] FAILED: job {job}'s log lacks its interrupted or resuming line")
        say(f"job {job}'s log: {stopped[0]}")
        say(f"job {job} resumed after the requeue: {resumed[0]} (Restarts={job_field(job, 'Restarts')})")
        status = run([*sweep, "--runs-root", "runs-slurm", "--status"])
        if "2 done" not in status.stdout.splitlines()[0]:
            raise SystemExit("[slurm_smoke] FAILED: --status does not list both items done")
        same_tables(local, tables("runs-slurm", "reports-slurm"))
        bad = run([*sweep, "--runs-root", "runs-slurm", *SLURM, "--partition", "nosuch"], check=False)
        lines = bad.stderr.strip().splitlines()
        if bad.returncode != 2 or len(lines) != 1 or "nosuch" not in lines[0]:
            raise SystemExit(
                f"[slurm_smoke] FAILED: an unknown partition gave exit {bad.returncode}: {bad.stderr}"
            )
        say(f"unknown partition: exit code 2, one line: {lines[0]}")
    finally:
        stop_daemons(procs)
    say(f"passed in {time.monotonic() - START:.0f} s (the cluster's part; the install is nox's)")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__.split("\n\n")[1])
    main(Path(sys.argv[1]).resolve())
