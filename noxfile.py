"""The entry points people type: `nox -s tests`, `nox -s lint`, and the project's jobs.

Every install passes the one constraints file (`-c constraints.txt`), and torch is installed in the
same pip call as the project, so a transitive dependency can never pick a different torch build
(a package that needs torch, installed before torch is pinned, would pull the newest torch the index
allows). Set LUSEG_TORCH_SPEC (e.g. "torch==2.15.0") to test another torch.
"""

from __future__ import annotations

import os
from pathlib import Path

import nox

nox.needs_version = ">=2025.2.9"
nox.options.sessions = ["tests", "lint"]
nox.options.reuse_venv = "yes"  # installing torch is the slow part of a session
nox.options.default_venv_backend = "venv"  # pip, so pip's config (local CPU torch wheel) applies
nox.options.error_on_external_run = True

ROOT = Path(__file__).parent
PYPROJECT = nox.project.load_toml("pyproject.toml")


def constraints() -> str:
    """Path of the constraints file, with the torch line swapped when LUSEG_TORCH_SPEC is set."""
    base = ROOT / "constraints.txt"
    spec = os.environ.get("LUSEG_TORCH_SPEC")
    if not spec:
        return str(base)
    lines = [spec if line.startswith("torch==") else line for line in base.read_text().splitlines()]
    swapped = ROOT / ".nox" / "constraints-torch-override.txt"
    swapped.parent.mkdir(exist_ok=True)
    swapped.write_text("\n".join(lines) + "\n")
    return str(swapped)


def install(session: nox.Session, *groups: str) -> None:
    deps = nox.project.dependency_groups(PYPROJECT, *groups) if groups else ()
    session.install("-c", constraints(), "torch", "-e", ".", *deps)
    # One thread per process keeps CI predictable on 2 cores; deterministic rerun files in tests.
    session.env.update(RERUN_STRICT="1", PYTHONHASHSEED="0")


@nox.session
def tests(session: nox.Session) -> None:
    """Run the test suite (pass pytest arguments after `--`)."""
    install(session, "test")
    session.run("pytest", "-q", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff check + ruff format --check."""
    session.install("-c", constraints(), *nox.project.dependency_groups(PYPROJECT, "lint"))
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")


@nox.session(default=False)
def ddp_smoke(session: nox.Session) -> None:
    """2 CPU processes (gloo) through the real torchrun path; evaluation must equal one process exactly."""
    install(session)
    tmp = Path(session.create_tmp())
    data, run = tmp / "toy", tmp / "runs" / "ddp" / "luseg_rgb"
    env = {"OMP_NUM_THREADS": "1"}
    torchrun = ("torchrun", "--standalone", "--nproc-per-node", "2")
    session.run("python", "tools/ddp_check.py", "make-data", str(data))
    session.run(
        *torchrun,
        "-m",
        "luseg.cli",
        "train",
        "--model",
        "luseg_rgb",
        "--profile",
        "smoke",
        "--data",
        str(data),
        "--out",
        str(run),
        "--force",
        "--set",
        "train.epochs=4",
        "data.size=[64,64]",
        env=env,
    )
    session.run(*torchrun, "-m", "luseg.cli", "evaluate", str(run), "--split", "test", env=env)
    session.run("python", "tools/ddp_check.py", "verify", str(run), env=env)


@nox.session(default=False)
def reproduce_tables(session: nox.Session) -> None:
    """The main job: simulate LunarSeg-sim if missing, run the sweeps, rebuild reports/ (default --profile cpu).

    Arguments after `--` go to `luseg reproduce`: `--profile smoke|cpu|paper`, `--npo-root ROOT`, `--device`.
    """
    install(session)
    session.run("luseg", "reproduce", *session.posargs)


@nox.session(default=False)
def tables(session: nox.Session) -> None:
    """Rebuild reports/ from the runs/ already there (no training)."""
    install(session)
    session.run("luseg", "report", "--runs", "runs", "--out", "reports", *session.posargs)


SLURM_TOOLS = ("munged", "slurmctld", "slurmd", "sbatch", "scontrol", "squeue", "sinfo")


@nox.session(default=False)
def slurm_smoke(session: nox.Session) -> None:
    """The smoke sweep through a real one-node Slurm on localhost (tools/slurm/smoke.py): requeue, resume,
    tables byte-identical to the local launcher. As root it installs Debian's slurm-wlm and munge if missing."""
    import shutil

    missing = [tool for tool in SLURM_TOOLS if shutil.which(tool) is None]
    if missing:
        if os.geteuid() != 0 or shutil.which("apt-get") is None:
            session.skip(
                f"slurm_smoke: {', '.join(missing)} missing, and installing slurm-wlm needs root and apt-get"
            )
        apt = {"DEBIAN_FRONTEND": "noninteractive"}
        session.run("apt-get", "update", "-qq", external=True, env=apt)
        session.run("apt-get", "install", "-y", "-qq", "--no-install-recommends", "slurm-wlm", "munge",
                    external=True, env=apt)  # fmt: skip
    session.install("-c", constraints(), "torch", "-e", ".[cluster]")
    session.env.update(PYTHONHASHSEED="0")
    session.run("python", "tools/slurm/smoke.py", str(Path(session.create_tmp()) / "slurm-smoke"))


@nox.session(default=False)
def trackers(session: nox.Session) -> None:
    """`luseg track` into MLflow and TensorBoard (fixture sweeps + two tiny live-logged trainings),
    exported twice, then checked through `mlflow server` and `tensorboard` HTTP APIs (tools/track_check.py)."""
    session.install("-c", constraints(), "torch", "-e", ".[track]")
    session.env.update(PYTHONHASHSEED="0", OMP_NUM_THREADS="1")
    session.run("python", "tools/track_check.py", str(Path(session.create_tmp()) / "track-check"))
