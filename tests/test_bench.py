"""`luseg bench` (luseg.benchmark.bench): rows, cost columns, JSON file, CLI errors, parity route."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import assert_refused, random_weight_run
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from luseg.benchmark.bench import (
    REQUIRED_KEYS,
    BenchOptions,
    parse_model,
    parse_precisions,
    run_bench,
    split_models,
)
from luseg.benchmark.measure import PeakMemory
from luseg.benchmark.synthetic import calibrate_batchnorm, random_batch
from luseg.cli import main
from luseg.config import resolve
from luseg.errors import LusegError
from luseg.models import build_model

CPU = torch.device("cpu")


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_cli_bench_rows_json_and_cost_columns(tmp_path, capsys):
    out = tmp_path / "bench" / "rows.json"
    args = [
        "bench",
        "--model",
        "luseg,luseg[model.contrastive_weight=0.0]",
        "--profile",
        "smoke",
        "--size",
        "64x64",
    ]
    args += [
        "--batch",
        "2",
        "--precision",
        "fp32,fp32_cl,bf16,fast",
        "--runs",
        "3",
        "--warmup",
        "1",
        "--threads",
        "1",
    ]
    assert main([*args, "--json", str(out), "--note", "test run"]) == 0
    printed = capsys.readouterr().out
    assert "luseg fast: median" in printed and "speed-up" in printed and f"wrote 8 rows to {out}" in printed

    rows = json.loads(out.read_text())
    assert [r["precision"] for r in rows] == ["fp32", "fp32_cl", "bf16", "fast"] * 2
    assert [f.name for f in out.parent.iterdir()] == ["rows.json"]  # atomic write: no temporary left over

    cfg = resolve("luseg", "smoke")["model"]
    model = build_model(cfg).eval()
    params = sum(p.numel() for p in model.parameters())
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(random_batch((64, 64), 2, CPU))
    gmacs = counter.get_total_flops() / 2e9

    for r in rows:
        assert set(REQUIRED_KEYS) <= set(r)
        assert r["size"] == [64, 64] and r["batch"] == 2 and r["device"] == "cpu"
        assert 0 < r["min_ms"] <= r["median_ms"] <= r["p90_ms"] and len(r["latencies_ms"]) == 3
        assert r["throughput_img_s"] == pytest.approx(2e3 / r["median_ms"])
        assert r["params"] == params
        assert r["gmacs"] > 0 and r["gmacs"] == pytest.approx(gmacs, rel=1e-9)
        assert r["peak_mem_mb"] > 100  # a python process with torch and a model loaded
        assert (
            r["hardware"]["threads"] == 1
            and r["hardware"]["cpu"]
            and r["hardware"]["torch"] == torch.__version__
        )
        assert r["weights"].startswith("random") and r["date"] and r["note"] == "test run"
        assert r["channels_last"] == (r["precision"] == "fp32_cl") or r["precision"] == "fast"
    fast = [r for r in rows if r["precision"] == "fast"]
    assert all(r["fast"]["folded"] == 74 and r["fast"]["norms_left"] == 0 for r in fast)
    assert rows[0]["speedup_vs_fp32"] == 1.0 and fast[0]["speedup_vs_fp32"] > 0
    # Stage II with and without CDFM: the same inference graph, recorded in every row.
    assert len({r["graph_sha"] for r in rows}) == 1
    assert rows[4]["model"] == "luseg[model.contrastive_weight=0.0]"
    assert (
        rows[4]["model_config"]["contrastive_weight"] == 0.0
        and rows[0]["model_config"]["contrastive_weight"] == 1.0
    )


def test_an_interrupted_bench_keeps_the_finished_rows(tmp_path):
    out = tmp_path / "rows.json"
    opts = BenchOptions(size=(64, 64), precisions=("fp32",), runs=1, warmup=0, profile="smoke")
    with pytest.raises(LusegError, match="no_such_model"):
        run_bench(["luseg_rgb", "no_such_model"], opts, out, progress=lambda s: None)
    rows = json.loads(out.read_text())
    assert [r["model"] for r in rows] == ["luseg_rgb"]


@pytest.mark.parametrize(
    "size, message",
    [
        ("100x640", "--size 100x640: height and width must be positive multiples of 32"),
        ("480", "--size '480': expected HEIGHTxWIDTH"),
        ("0x64", "--size 0x64: height and width must be positive multiples of 32"),
    ],
)
def test_bad_size_is_a_one_line_error(size, message, capsys):
    assert main(["bench", "--model", "luseg", "--profile", "smoke", "--size", size]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1


def test_other_argument_errors(capsys):
    cases = [
        (["--precision", "fp33"], "--precision 'fp33': expected one of fp32"),
        (["--precision", "tf32"], "--precision tf32 needs a CUDA device; on cpu use one of fp32, fp32_cl"),
        (["--precision", "fp16"], "--precision 'fp16': expected one of fp32, fp32_cl, tf32, bf16, fast_fp32"),
        (["--threads", "0"], "--threads 0: must be >= 1"),
        (["--runs", "0"], "--runs 0: must be >= 1"),
        (["--model", "luseg[a=1"], "unbalanced brackets"),
    ]
    assert_refused(capsys, ["bench", "--model", "luseg", "--profile", "smoke"], cases)
    assert main(["bench"]) == 2 and "give --model" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main(["bench", "--model", "luseg", "--device", "cuda"]) == 2
        assert "--device cuda: CUDA is not available" in capsys.readouterr().err


def test_parse_models_and_precisions():
    specs = split_models("luseg, inconseg[model.encoder_depth=18;model.num_classes=3],clft")
    assert [parse_model(s) for s in specs] == [
        ("luseg", "luseg", []),
        (
            "inconseg[model.encoder_depth=18;model.num_classes=3]",
            "inconseg",
            ["model.encoder_depth=18", "model.num_classes=3"],
        ),
        ("clft", "clft", []),
    ]
    assert parse_precisions("fp32, fast,fast_compile", CPU) == ["fp32", "fast", "fast_compile"]
    with pytest.raises(LusegError, match="cuda_graphs needs a CUDA device"):
        parse_precisions("cuda_graphs", CPU)
    with pytest.raises(LusegError, match="expected NAME or NAME"):
        parse_model("luseg[a=1")  # a spec given to run_bench directly, without split_models


def test_peak_memory_sees_a_large_allocation():
    with PeakMemory(CPU) as small:
        torch.ones(1000)
    with PeakMemory(CPU) as big:
        x = torch.ones(64, 2**20)  # 256 MB, touched
        del x
    assert "RSS" in big.kind
    if big.kind.endswith("(VmHWM)"):  # reset per row: the big block shows, then is gone again
        assert big.peak_mb - small.peak_mb > 200
        with PeakMemory(CPU) as after:
            pass
        assert big.peak_mb - after.peak_mb > 200


def test_calibrate_batchnorm_averages_the_batch_statistics():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(4))
    batches = [random_batch((8, 8), 2, CPU, seed=s) for s in (1, 2)]

    class Wrap(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, b):
            return {"logits": self.net(b["rgb"])}

    calibrate_batchnorm(Wrap(), batches)
    with torch.no_grad():
        means = [net[0](b["rgb"]).mean((0, 2, 3)) for b in batches]
    assert not net[1].training and net[1].momentum == 0.1
    assert torch.allclose(net[1].running_mean, (means[0] + means[1]) / 2, atol=1e-6)


def test_parity_route_on_a_run_folder(tmp_path, capsys):
    run = random_weight_run(tmp_path, n_train=2, n_test=3)
    out = tmp_path / "parity.json"
    assert main(["bench", "--parity", str(run.path), "--threads", "1", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"parity {run.path} (test, 3 images): same class")
    res = json.loads(out.read_text())
    assert res["images"] == 3 and res["pixels"] == 3 * 64 * 64
    assert 0.9 <= res["same_class"] <= 1.0  # bf16 (or fp32 on CPUs without bf16) vs fp32 on a random model
    assert 0.0 <= res["miou_reference"] <= 1.0 and 0.0 <= res["miou_fast"] <= 1.0
    assert res["miou_delta"] == pytest.approx(100 * (res["miou_fast"] - res["miou_reference"]))
    assert res["fast"]["folded"] > 0 and res["targets"] == {"same_class": 0.995, "miou_delta_points": 0.2}
    assert sum(map(sum, res["confusion_reference"])) == sum(map(sum, res["confusion_fast"])) > 0


def test_interleaved_rows_are_timed_side_by_side(tmp_path, capsys):
    out = tmp_path / "rows.json"
    base = ["bench", "--model", "luseg_rgb", "--profile", "smoke", "--size", "64x64", "--threads", "1"]
    args = [*base, "--precision", "fp32,fp32_cl,fast", "--runs", "3", "--warmup", "1", "--interleave"]
    assert main([*args, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["precision"] for r in rows] == ["fp32", "fp32_cl", "fast"]
    assert all(r["interleaved"] and len(r["latencies_ms"]) == 3 for r in rows)
    assert len({tuple(r["load_avg_1m"]) for r in rows}) == 1  # one stretch of time for all three
    assert len({r["neighbour_cpus"] for r in rows}) == 1 and rows[0]["neighbour_cpus"] >= 0
    assert all("every interleaved form loaded" in r["peak_mem_kind"] for r in rows)
    assert rows[1]["channels_last"] and not rows[0]["channels_last"]  # fp32_cl had its own copy
    assert rows[2]["fast_form"].startswith("torch_") and rows[2]["fast_form_why"] == "forced"  # conftest
    capsys.readouterr()
    assert main([*base, "--precision", "fp32,fp32", "--interleave"]) == 2
    assert "--interleave: a precision is given twice" in capsys.readouterr().err


@pytest.mark.real_cpu_form
def test_the_fast_row_names_the_form_it_measured_then_reuses_it(tmp_path, capsys):
    out = tmp_path / "rows.json"
    args = ["bench", "--model", "luseg_rgb", "--profile", "smoke", "--size", "64x64", "--threads", "1"]
    args += ["--runs", "2", "--warmup", "1", "--interleave", "--json", str(out)]
    assert main([*args, "--precision", "fp32,fast"]) == 0
    fp32, fast = json.loads(out.read_text())
    choice = fast["fast_choice"]
    assert "fast_form" not in fp32 and "fast_choice" not in fp32
    assert fast["fast_form_why"] == "measured" and fast["fast_form"] == choice["form"]
    assert {"eager_fp32", "torch_fp32_nchw", "torch_fp32_cl"} <= set(choice["median_ms"])
    key = choice["key"]
    assert key["model"].startswith("luseg_rgb:") and key["inputs"]["rgb"] == [1, 3, 64, 64]
    assert key["cpu_flags"] == fast["hardware"]["cpu_flags"] and choice["cost_s"] > 0
    assert f"[{fast['fast_form']}, measured: " in capsys.readouterr().out
    assert main([*args, "--precision", "fast"]) == 0
    (again,) = json.loads(out.read_text())
    assert again["fast_form"] == fast["fast_form"] and again["fast_form_why"] == "cached"
    assert again["fast_choice"]["median_ms"] == choice["median_ms"]


def test_neighbour_load_counts_other_processes_and_not_this_one(monkeypatch):
    import resource
    import subprocess
    import sys

    from luseg.benchmark import measure

    spin = "import time\nend = time.process_time() + 0.8\nwhile time.process_time() < end: pass"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with measure.NeighbourLoad() as shared:  # another process burns 0.8 CPU seconds inside the window
        subprocess.run([sys.executable, "-c", spin], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if shared.cpus is None:
        pytest.skip("no /proc/stat on this system")
    child = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    # unrelated processes can only add to it, so the child's share is a lower bound (ticks are 10 ms)
    assert shared.cpus * shared.seconds >= child - 0.05

    # this process' own CPU time is taken out: the machine busy 3 s over 2 s of wall, 1 s of it ours
    machine, own, wall = iter([100.0, 103.0]), iter([5.0, 6.0]), iter([10.0, 12.0])
    monkeypatch.setattr(measure, "_machine_busy_s", lambda: next(machine))
    monkeypatch.setattr(measure.time, "process_time", lambda: next(own))
    monkeypatch.setattr(measure.time, "perf_counter", lambda: next(wall))
    with measure.NeighbourLoad() as others:
        pass
    monkeypatch.undo()  # the clocks are the time module's own: give them back at once
    assert others.cpus == 1.0 and others.seconds == 2.0
