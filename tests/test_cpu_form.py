"""The fast path's choice per CPU (luseg.inference.ort_form, issue 14 item 1): bf16 where native, ONNX
Runtime int8 where the CPU has VNNI but no native bf16, fp32 folding elsewhere — and the int8 form itself."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import random_weight_run
from test_precision import Tiny

from luseg.cli import main
from luseg.inference import ort_form
from luseg.inference.precision import prepared

CPU = torch.device("cpu")
MACHINES = {  # relevant /proc/cpuinfo flags, native bf16 -> the form `fast` must take
    "Sapphire Rapids (AMX)": (["avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_int8"], True, "bf16"),
    "Ice Lake (AVX-512 VNNI, no bf16)": (["avx2", "avx512f", "avx512_vnni"], False, "int8"),
    "Alder Lake (AVX-VNNI)": (["avx2", "avx_vnni"], False, "int8"),
    "Zen 2 (AVX2 only)": (["avx2"], False, "fp32"),
}  # fmt: skip


@pytest.mark.real_cpu_form
@pytest.mark.parametrize("machine", sorted(MACHINES))
def test_the_choice_follows_the_flags(machine, monkeypatch):
    flags, bf16, expected = MACHINES[machine]
    monkeypatch.setattr(ort_form, "cpu_features", lambda: flags)
    monkeypatch.setattr(ort_form, "native_bf16", lambda device="cpu": bf16)
    form, why = ort_form.best_cpu_form()
    assert form == expected and why


@pytest.mark.real_cpu_form
def test_vnni_without_onnxruntime_stays_on_the_torch_path(monkeypatch):
    monkeypatch.setattr(ort_form, "cpu_features", lambda: ["avx2", "avx512_vnni"])
    monkeypatch.setattr(ort_form, "native_bf16", lambda device="cpu": False)
    monkeypatch.setattr(ort_form.importlib.util, "find_spec", lambda name: None)
    assert ort_form.best_cpu_form() == (
        "fp32",
        "avx512_vnni but onnxruntime is not installed (the `onnx` extra)",
    )


def test_fast_takes_the_int8_form_where_it_is_chosen(monkeypatch):
    monkeypatch.setattr(ort_form, "best_cpu_form", lambda: ("int8", "avx512_vnni without native bf16"))
    torch.manual_seed(0)
    model = Tiny().eval()
    batch = {"rgb": torch.rand(2, 3, 32, 32), "depth": torch.rand(2, 1, 32, 32)}
    with prepared("fast", model, batch, CPU) as (fn, inputs, facts):
        got = fn(inputs)["logits"]
    assert facts["fast_form"] == "int8" and facts["int8"]["format"] == "QDQ" and "fast" not in facts
    with torch.no_grad():
        ref = model(batch)["logits"]
    assert got.shape == ref.shape and got.dtype == torch.float32
    assert 0 < (got - ref).abs().max() < 0.1 * ref.abs().max()  # quantized, and close


def test_parity_of_the_int8_form_calibrates_on_training_frames(tmp_path, capsys):
    run = random_weight_run(tmp_path, n_train=3, n_test=2)
    out = tmp_path / "parity.json"
    args = ["bench", "--parity", str(run.path), "--precision", "fp32,onnxruntime_int8", "--threads", "1"]
    assert main([*args, "--json", str(out)]) == 0
    assert "int8 QDQ calibrated on training frames" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert (
        res["precision"] == "onnxruntime_int8" and res["int8"]["calibration_frames"] == 3
    )  # the train split
    assert res["images"] == 2 and 0.5 <= res["same_class"] <= 1.0
