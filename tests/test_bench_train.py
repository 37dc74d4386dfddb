import json

from conftest import assert_refused

from luseg.cli import main


def test_bench_train_rows(tmp_path):
    out = tmp_path / "train.json"
    argv = [
        "bench-train",
        "--model",
        "luseg,luseg_rgb",
        "--profile",
        "smoke",
        "--size",
        "64x64",
        "--steps",
        "2",
    ]
    assert main([*argv, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [(r["model"], r["precision"]) for r in rows] == [
        ("luseg", "fp32"), ("luseg", "bf16"), ("luseg_rgb", "fp32"), ("luseg_rgb", "bf16"),
    ]  # fmt: skip
    for r in rows:
        assert len(r["step_seconds"]) == 2 and r["train_images_per_s"] > 0 and r["batch"] == 2
        assert r["hardware"]["cpu_cores"] >= 1 and r["peak_mem_mb"] > 0


def test_bench_train_refuses_bad_sizes_and_precisions_in_one_line(capsys):
    cases = [
        (["--size", "100x64"], "--size 100x64: height and width must be positive multiples of 32"),
        (["--precision", "fp32,fast"], "--precision 'fast': expected one of fp32, bf16, amp"),
        (["--precision", "amp"], "--precision amp needs a CUDA device; on cpu use one of fp32, bf16"),
    ]
    assert_refused(capsys, ["bench-train", "--model", "luseg_rgb", "--profile", "smoke"], cases)
