"""The forms `fast` measures on each CPU (luseg.inference.cpu_forms): bf16 only where native, ONNX Runtime
int8 only where the CPU has VNNI — and the int8 form itself."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import onnxruntime
import pytest
import torch
from conftest import random_weight_run
from test_precision import Tiny
from torch import nn

from luseg.cli import main
from luseg.errors import LusegError
from luseg.inference.cpu_forms import FORMS, candidates
from luseg.inference.onnx import export_onnx, run_logits, session
from luseg.inference.onnx_int8 import gate_nodes, parse_fp32_parts, quantize_int8, stem_nodes
from luseg.inference.ort_form import REFERENCE_ARITHMETIC
from luseg.inference.precision import prepared

CPU = torch.device("cpu")
EAGER_AND_TORCH = ("eager_fp32", "torch_fp32_nchw", "torch_fp32_cl")
MACHINES = {  # relevant /proc/cpuinfo flags, native bf16 -> the forms `fast` measures there
    "Sapphire Rapids (AMX)": (["avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_int8"], True,
                              (*EAGER_AND_TORCH, "torch_bf16_nchw", "torch_bf16_cl", "ort_fp32", "ort_int8")),
    "Ice Lake (AVX-512 VNNI, no bf16)": (["avx2", "avx512f", "avx512_vnni"], False,
                                         (*EAGER_AND_TORCH, "ort_fp32", "ort_int8")),
    "Alder Lake (AVX-VNNI)": (["avx2", "avx_vnni"], False, (*EAGER_AND_TORCH, "ort_fp32", "ort_int8")),
    "Zen 2 / Zen 3 (AVX2 only)": (["avx2"], False, (*EAGER_AND_TORCH, "ort_fp32")),
}  # fmt: skip


@pytest.mark.parametrize("machine", sorted(MACHINES))
def test_the_candidates_follow_the_flags(machine):
    flags, bf16, expected = MACHINES[machine]
    names, left_out = candidates(flags, bf16, onnxruntime=True)
    assert names == expected
    assert set(names) | set(left_out) == set(FORMS) and not set(names) & set(left_out)
    assert all(left_out.values())  # every form not tried says why


def test_without_onnxruntime_only_eager_and_torch_are_candidates():
    names, left_out = candidates(["avx2", "avx512_vnni"], False, onnxruntime=False)
    assert names == EAGER_AND_TORCH
    assert left_out["ort_int8"] == left_out["ort_fp32"] == "onnxruntime is not installed"


def test_fast_takes_the_int8_form_where_it_is_forced(monkeypatch):
    monkeypatch.setenv("LUSEG_FAST_FORM", "ort_int8")
    torch.manual_seed(0)
    model = Tiny().eval()
    batch = {"rgb": torch.rand(2, 3, 32, 32), "depth": torch.rand(2, 1, 32, 32)}
    with prepared("fast", model, batch, CPU) as (fn, inputs, facts):
        got = fn(inputs)["logits"]
    assert facts["fast_form"] == "ort_int8" and facts["fast_form_why"] == "forced"
    assert facts["int8"]["format"] == "QDQ" and "fast" not in facts
    with torch.no_grad():
        ref = model(batch)["logits"]
    assert got.shape == ref.shape and got.dtype == torch.float32
    assert 0 < (got - ref).abs().max() < 0.1 * ref.abs().max()  # quantized, and close


@pytest.mark.parametrize("form", ["onnxruntime_int8", "int8_reference"])
def test_parity_of_the_int8_form_calibrates_on_training_frames(form, tmp_path, capsys):
    run = random_weight_run(tmp_path, n_train=3, n_test=2)
    out = tmp_path / "parity.json"
    args = ["bench", "--parity", str(run.path), "--precision", f"fp32,{form}", "--threads", "1"]
    assert main([*args, "--json", str(out)]) == 0
    assert "int8 QDQ calibrated on training frames" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["precision"] == form and res["int8"]["calibration_frames"] == 3  # the train split
    assert res["images"] == 2 and 0.5 <= res["same_class"] <= 1.0
    assert res["targets"] == {"same_class": 0.99, "miou_delta_points": 0.5}  # the int8 targets
    assert res["int8"]["fp32_parts"] == ["gates", "stems"]  # the default
    if form == "int8_reference":  # the VNNI model: 8-bit weights whatever this CPU has, run unfused
        assert res["int8"]["reduce_range"] is False and res["int8"]["arithmetic"] == REFERENCE_ARITHMETIC


class Convs(nn.Module):
    """Three 3x3 convs with ReLU, 24 channels: enough accumulation for int8 rounding to show."""

    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(3, 24, 3, padding=1), nn.ReLU(), nn.Conv2d(24, 24, 3, padding=1), nn.ReLU(),
            nn.Conv2d(24, 3, 3, padding=1),
        )  # fmt: skip

    def forward(self, batch):
        return {"logits": self.body(batch["rgb"])}


def test_reference_arithmetic_gives_the_int8_kernels_answers(tmp_path):
    """The same QDQ file, fused into ONNX Runtime's int8 kernels and run unfused (fp32 products of the
    quantized values), gives the same classes: 7-bit weights, which no x86 kernel saturates."""
    torch.manual_seed(0)
    model = Convs().eval()
    frames = [{"rgb": torch.rand(1, 3, 32, 32), "depth": torch.rand(1, 1, 32, 32)} for _ in range(4)]
    export_onnx(model, (32, 32), tmp_path / "m.onnx")
    quantize_int8(tmp_path / "m.onnx", tmp_path / "q.onnx", frames, reduce_range=True)
    test = {"rgb": torch.rand(4, 3, 32, 32), "depth": torch.rand(4, 1, 32, 32)}
    fused, unfused = session(tmp_path / "q.onnx", 1), session(tmp_path / "q.onnx", 1, fused=False)
    level = onnxruntime.GraphOptimizationLevel
    assert unfused.get_session_options().graph_optimization_level == level.ORT_DISABLE_ALL
    assert fused.get_session_options().graph_optimization_level == level.ORT_ENABLE_ALL
    kernels, reference = run_logits(fused, test), run_logits(unfused, test)
    fp32 = model(test)["logits"].detach().numpy()
    assert 0 < abs(reference - fp32).max()  # quantized: not the fp32 answer ...
    assert abs(kernels - reference).max() <= 0.02 * abs(fp32).max()  # ... but the kernels' one
    assert (kernels.argmax(1) == reference.argmax(1)).mean() >= 0.995
    print("max |kernels - reference|", abs(kernels - reference).max(), "max |fp32|", abs(fp32).max())


def test_a_bad_int8_fp32_flag_is_one_line_before_any_work(capsys):
    assert main(["bench", "--model", "luseg", "--profile", "smoke", "--int8-fp32", "gate"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --int8-fp32 'gate': expected none or a comma list of gates, stems"


def test_reference_arithmetic_is_never_timed(capsys):
    assert (
        main(["bench", "--model", "luseg", "--profile", "smoke", "--precision", "fp32,int8_reference"]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert "int8_reference: answers only" in err and "--parity" in err and len(err.splitlines()) == 1


class Gated(nn.Module):
    """conv -> squeeze-excitation gate (pool, two FCs, sigmoid) -> conv: a channel-attention decoder block."""

    def __init__(self) -> None:
        super().__init__()
        self.conv_in, self.conv_out = nn.Conv2d(3, 16, 3, padding=1), nn.Conv2d(16, 3, 1)
        self.fc1, self.fc2 = nn.Linear(16, 4), nn.Linear(4, 16)

    def forward(self, batch):
        x = torch.relu(self.conv_in(batch["rgb"]))
        gate = torch.sigmoid(self.fc2(torch.relu(self.fc1(x.mean((2, 3))))))
        return {"logits": self.conv_out(x * gate[:, :, None, None])}


@pytest.mark.parametrize("keep", [(), ("gates",), ("stems",), ("gates", "stems")])
def test_the_fp32_parts_stay_unquantized(keep, tmp_path):
    onnx = pytest.importorskip("onnx")
    torch.manual_seed(0)
    frames = [{"rgb": torch.rand(1, 3, 16, 16), "depth": torch.rand(1, 1, 16, 16)} for _ in range(2)]
    export_onnx(Gated().eval(), (16, 16), tmp_path / "m.onnx")
    facts = quantize_int8(tmp_path / "m.onnx", tmp_path / "q.onnx", frames, reduce_range=True, keep_fp32=keep)
    graph = onnx.load(str(tmp_path / "q.onnx")).graph
    made_by = {o: n.op_type for n in graph.node for o in n.output}

    def reads_quantized(op_type: str) -> bool:  # its first input comes out of a DequantizeLinear
        return made_by.get(next(n for n in graph.node if n.op_type == op_type).input[0]) == "DequantizeLinear"

    convs = [n for n in graph.node if n.op_type == "Conv"]
    first_conv_reads_quantized = made_by.get(convs[0].input[0]) == "DequantizeLinear"
    assert facts["fp32_parts"] == list(keep)
    assert reads_quantized("Sigmoid") == ("gates" not in keep)  # the gate's sigmoid
    assert first_conv_reads_quantized == ("stems" not in keep)  # the rgb input itself
    assert made_by.get(convs[1].input[0]) == "DequantizeLinear"  # the last conv stays int8 either way
    assert (facts["fp32_nodes"] > 0) == bool(keep)


def test_the_fp32_parts_are_checked_in_one_line(tmp_path):
    with pytest.raises(LusegError, match="int8 keep_fp32 'some': expected parts of gates, stems"):
        quantize_int8(tmp_path / "m.onnx", tmp_path / "q.onnx", [], keep_fp32=("some",))
    assert parse_fp32_parts("gates, stems") == ("gates", "stems") and parse_fp32_parts("none") == ()
    with pytest.raises(LusegError, match="--int8-fp32 'gate': expected none or a comma list of gates, stems"):
        parse_fp32_parts("gate")


class Tokens(nn.Module):
    """A patch embedding, two pre-norm residual MLP blocks on the token stream, and a 1x1 head."""

    def __init__(self) -> None:
        super().__init__()
        self.embed, self.head = nn.Conv2d(3, 8, 4, stride=4), nn.Conv2d(8, 3, 1)
        self.norms = nn.ModuleList(nn.LayerNorm(8) for _ in range(2))
        self.mlps = nn.ModuleList(nn.Linear(8, 8) for _ in range(2))

    def forward(self, batch):
        x = self.embed(batch["rgb"])  # B, 8, H/4, W/4
        b, c, h, w = x.shape
        t = x.flatten(2).transpose(1, 2)
        for norm, mlp in zip(self.norms, self.mlps):
            t = t + mlp(norm(t))
        return {"logits": self.head(t.transpose(1, 2).reshape(b, c, h, w))}


def test_a_stem_runs_along_the_residual_stream_up_to_the_next_layers(tmp_path):
    onnx = pytest.importorskip("onnx")
    export_onnx(Tokens().eval(), (16, 16), tmp_path / "m.onnx")
    model = onnx.shape_inference.infer_shapes(onnx.load(str(tmp_path / "m.onnx")))
    ops = {n.name: n.op_type for n in model.graph.node}
    stem = [ops[name] for name in stem_nodes(model)]
    assert stem.count("Conv") == 1 and "MatMul" not in stem  # the embedding, not the blocks' layers
    assert stem.count("LayerNormalization") == 2 and stem.count("Add") >= 2  # the residual stream
    assert gate_nodes(model) == []  # no per-channel vectors in this network


def test_the_int8_exclusion_study_runs_on_a_trained_run(tmp_path, capsys):
    """experiments/int8_sensitivity.py: one row for the kept parts, one per group, each a real parity."""
    path = Path(__file__).parents[1] / "experiments" / "int8_sensitivity.py"
    spec = importlib.util.spec_from_file_location("int8_sensitivity", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    run = random_weight_run(tmp_path, n_train=3, n_test=2)
    rows = script.main([str(run.path), "--group", "convs=Conv", "--calibration-frames", "2"])
    assert [r["group"] for r in rows] == ["keep only", "convs"]
    assert rows[0]["fp32_nodes"] == 0 < rows[1]["fp32_nodes"]
    assert all(0.0 <= r["same_class"] <= 1.0 and r["pixels"] > 0 for r in rows)
    assert "nodes in fp32" in capsys.readouterr().out
