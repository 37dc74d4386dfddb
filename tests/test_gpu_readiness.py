"""GPU readiness that a CPU can check: `experiments/gpu_bench.sh` runs the bench path end
to end (on the CPU here, with DEVICE=cpu) and refuses in one line when no GPU is visible."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from luseg.config import EXPERIMENTS

SCRIPT = EXPERIMENTS.resolve().parent / "experiments" / "gpu_bench.sh"


def run_script(tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    settings = {"PYTHON": sys.executable, "MODELS": "luseg_rgb", "PROFILE": "smoke", "SIZE": "64x96",
                "RUNS": "2", "WARMUP": "1", "OUT": str(tmp_path / "rows.json"), "OMP_NUM_THREADS": "1", **env}  # fmt: skip
    return subprocess.run(
        ["bash", str(SCRIPT), "--threads", "1"],
        env={**os.environ, **settings},
        capture_output=True,
        text=True,
    )


def test_the_gpu_bench_script_writes_rows_on_any_device(tmp_path):
    done = run_script(tmp_path, DEVICE="cpu", PRECISIONS="fp32,fast")
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "rows.json").read_text())
    assert [r["precision"] for r in rows] == ["fp32", "fast"] and {r["device"] for r in rows} == {"cpu"}
    assert all(r["size"] == [64, 96] and r["hardware"]["cpu_flags"] is not None for r in rows)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is visible: the script would measure it")
def test_without_a_gpu_the_script_says_so_and_measures_nothing(tmp_path):
    done = run_script(tmp_path, DEVICE="cuda")
    assert done.returncode == 1 and not (tmp_path / "rows.json").exists()
    assert "no CUDA GPU visible to torch" in done.stderr and done.stderr.count("\n") == 1
