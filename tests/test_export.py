"""`luseg export RUN --format onnx` (luseg/interop/onnx_export.py; luseg/inference/onnx.py, onnx_int8.py).

Each model of the main table, at a small size with every weight and BN statistic randomised, is saved
as a run folder over a toy LunarSeg dataset; the export must run in ONNX Runtime and give eager's
logits (max |Δ| within float32 rounding, ≥ 99.9 % argmax agreement, also at another batch size than
the one traced). LuSeg's run names a Stage I teacher file that does not exist: the export never needs it.
int8 is checked once, on a small trained network; refusals are one line and leave no file behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from conftest import TinyRGBD  # noqa: E402

from luseg.atomic import atomic_torch_save  # noqa: E402
from luseg.cli import main  # noqa: E402
from luseg.config import resolve  # noqa: E402
from luseg.data.toy import write_toy_dataset  # noqa: E402
from luseg.evaluation.evaluate import inference_config  # noqa: E402
from luseg.hardware import cpu_features  # noqa: E402
from luseg.inference.onnx import run_logits, session  # noqa: E402
from luseg.interop import onnx_export  # noqa: E402
from luseg.interop.onnx_export import export_run, sidecar  # noqa: E402
from luseg.models.registry import build_model, register_model  # noqa: E402
from luseg.runs import Run, read_json  # noqa: E402

SIZE = (32, 64)  # H, W: the smallest that every backbone's stride (32) and CLFT's patches (16) divide
SMALL = {  # tiny, non-paper sizes: seconds on a CPU (as tests/test_import_weights.py)
    "luseg_rgb": {"model.encoder_depth": 18},
    "luseg": {"model.encoder_depth": 18, "model.teacher_checkpoint": "/nonexistent/stage1/best.pt"},
    "inconseg": {"model.encoder_depth": 18},
    "potcrackseg": {"model.backbone": "b0", "model.embed_dim": 32},
    "clft": {"model.variant": "tiny", "model.vit_depth": 4, "model.resample_dim": 32},
}


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> Path:
    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "data", n_train=6, n_val=2, n_test=5, size=SIZE)


def randomised(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Every weight and BN statistic moved off its initial value (so no layer is an identity)."""
    torch.manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.running_mean.normal_(0, 0.1)
                m.running_var.uniform_(0.5, 1.5)
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model.eval()


def write_run(folder: Path, cfg: dict, model: torch.nn.Module) -> Path:
    run = Run(folder)
    run.write_config(cfg)
    atomic_torch_save({"model": model.state_dict(), "epoch": 0}, run.best)
    run.mark_done()
    return folder


def model_run(name: str, toy: Path, folder: Path) -> tuple[Path, torch.nn.Module]:
    overrides = {**SMALL[name], "data.root": str(toy), "data.size": list(SIZE)}
    cfg = resolve(name, "smoke", "reference", overrides)
    model = randomised(build_model(inference_config(cfg)))
    return write_run(folder, cfg, model), model


@pytest.mark.parametrize("name", list(SMALL))
def test_every_main_table_model_round_trips_through_onnx_runtime(name, toy, tmp_path):
    run, model = model_run(name, toy, tmp_path / name)
    out = tmp_path / "export" / f"{name}.onnx"
    record = export_run(run, out, frames=4, runs=0)
    fp32 = record["validation"]["fp32"]
    assert fp32["argmax_agreement"] >= 0.999 and fp32["pixels"] == 4 * SIZE[0] * SIZE[1]
    assert fp32["max_abs_diff"] <= 1e-4 * max(1.0, fp32["max_abs_logit"])
    assert read_json(sidecar(out)) == json.loads(json.dumps(record))
    assert record["inputs"]["rgb"] == ["batch", 3, *SIZE] and record["outputs"]["logits"] == [
        "batch",
        3,
        *SIZE,
    ]
    # luseg_rgb never reads depth, so its file has no depth input; every other model has both.
    assert sorted(record["inputs"]) == (["rgb"] if name == "luseg_rgb" else ["depth", "rgb"])
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]
    if name == "luseg":  # the run names a Stage I teacher file that does not exist: never loaded
        assert not Path(Run(run).read_config()["model"]["teacher_checkpoint"]).exists()
    if name == "clft":  # its position embedding is resampled (bicubic, antialiased) by our symbolic
        nodes = onnx.load(str(out)).graph.node
        assert any(
            n.op_type == "Resize" and ("antialias", 1) in [(a.name, a.i) for a in n.attribute] for n in nodes
        )

    # Independently of the command: a batch of 3 (it was traced at 2) gives eager's logits.
    g = torch.Generator().manual_seed(1)
    batch = {"rgb": torch.rand(3, 3, *SIZE, generator=g), "depth": torch.rand(3, 1, *SIZE, generator=g)}
    with torch.no_grad():
        expected = model(batch)["logits"].numpy()
    got = run_logits(session(out, threads=1), batch)
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() <= 1e-4 * max(1.0, np.abs(expected).max())
    assert np.mean(got.argmax(1) == expected.argmax(1)) >= 0.999


class ExportTiny(TinyRGBD):
    pass


register_model("export_tiny")(ExportTiny)


STEPS = 150  # enough for the toy discs (dark = negative, bright = positive): test mIoU ≈ 1


def trained_tiny_run(toy: Path, folder: Path) -> Path:
    """A 3x3-conv network fitted on the toy training frames: int8 is judged on a model that finds the
    obstacles with margins (random weights put many pixels on near-ties, or predict one class only)."""
    from luseg.data import build_dataset

    cfg = resolve("luseg_rgb", "smoke", "reference", {"data.root": str(toy), "data.size": list(SIZE)})
    cfg["model"] = {"name": "export_tiny", "width": 8}
    torch.manual_seed(0)
    model = build_model(cfg["model"])
    train = build_dataset(cfg["data"], "train", train=False)
    batch = {k: torch.stack([train[i][k] for i in range(len(train))]) for k in ("rgb", "depth", "label")}
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    for _ in range(STEPS):
        loss = model.loss(model(batch), batch)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    return write_run(folder, cfg, model.eval())


def test_int8_export_is_calibrated_agrees_and_is_timed(toy, tmp_path, capsys):
    run = trained_tiny_run(toy, tmp_path / "tiny")
    out = tmp_path / "tiny-int8.onnx"
    args = ["export", str(run), "--precision", "int8", "--out", str(out), "--frames", "5",
            "--calib-frames", "6", "--runs", "2", "--threads", "1"]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "int8 vs PyTorch eager fp32: argmax agreement" in printed and f"wrote {out}" in printed
    record = read_json(sidecar(out))
    assert record["precision"] == "int8" and record["quantization"]["format"] == "QDQ"
    assert record["quantization"]["calibration_frames"] == 6  # the whole (toy) training split
    assert record["bytes"] == out.stat().st_size
    graph = onnx.load(str(out)).graph  # int8 weights behind DequantizeLinear nodes (QDQ)
    assert {"QuantizeLinear", "DequantizeLinear"} <= {n.op_type for n in graph.node}
    assert any(t.data_type == onnx.TensorProto.INT8 for t in graph.initializer)
    int8 = record["validation"]["int8"]
    assert int8["miou_eager"] >= 0.9  # the reference finds the obstacles: agreement is not all-background
    # The int8 goal (>= 99 % same argmax, |ΔmIoU| <= 0.5 points) holds on this well-fitted network (measured: 100 % of pixels, max |Δlogit| 0.5 of 19).
    assert int8["argmax_agreement"] >= 0.99 and abs(int8["miou_delta_points"]) <= 0.5 and int8["meets_goal"]
    assert 0 < int8["max_abs_diff"] < 0.1 * int8["max_abs_logit"]  # quantized (not fp32), but close
    assert record["validation"]["fp32"]["argmax_agreement"] >= 0.999
    rows = record["latency"]["rows"]
    assert set(rows) == {"torch_eager_fp32", "ort_fp32", "ort_int8"} and record["latency"]["threads"] == 1
    assert all(len(r["latencies_ms"]) == 2 and r["median_ms"] > 0 for r in rows.values())
    assert record["hardware"]["cpu_flags"] == cpu_features() and "cpu_microarch" in record["hardware"]
    assert record["quantization"]["reduce_range"] == (not record["hardware"]["vnni"])


def test_refusals_are_one_line_and_leave_no_file(toy, tmp_path, capsys, monkeypatch):
    run, _ = model_run("luseg_rgb", toy, tmp_path / "run")
    out = tmp_path / "out" / "m.onnx"

    def refused(*extra: str, run_dir: Path = run) -> str:
        capsys.readouterr()
        assert main(["export", str(run_dir), "--out", str(out), "--runs", "0", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ")
        return err

    assert "nowhere: not a run folder (no config.yaml)" in refused(run_dir=tmp_path / "nowhere")
    assert "format 'tflite' is not supported (supported: onnx)" in refused("--format", "tflite")
    assert "precision 'fp16' is not supported (supported: fp32, int8)" in refused("--precision", "fp16")
    assert "nosuch.txt: missing split file" in refused("--split", "nosuch")
    assert "--frames / --calib-frames must be >= 1" in refused("--frames", "0")

    # ONNX Runtime disagreeing with eager (here: made to) fails the export and writes nothing.
    real = onnx_export.run_logits
    monkeypatch.setattr(onnx_export, "run_logits", lambda sess, batch: -real(sess, batch))
    err = refused()
    assert "agrees with PyTorch eager on only" in err and "nothing written" in err
    assert not out.parent.exists() or not list(out.parent.iterdir())
