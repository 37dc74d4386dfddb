"""luseg.hardware: the CPU's name and bf16 capability that every bench row and env.json records."""

from __future__ import annotations

from pathlib import Path

import torch

import luseg.hardware
from luseg.hardware import cpu_flags, cpu_name, native_bf16
from luseg.runs import environment


def test_cpu_name_is_the_model_name_and_lands_in_env_json():
    name = cpu_name()
    assert isinstance(name, str) and name
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        models = [
            ln.split(":", 1)[1].strip()
            for ln in cpuinfo.read_text().splitlines()
            if ln.startswith("model name")
        ]
        if models:
            assert name == models[0]
    assert environment(torch.device("cpu"))["device_name"] == name


def test_native_bf16_falls_back_to_the_cpu_flags(monkeypatch):
    monkeypatch.setattr(luseg.hardware.torch.cpu, "get_capabilities", lambda: {}, raising=False)
    assert native_bf16("cpu") == bool({"amx_bf16", "avx512_bf16"} & cpu_flags())
    monkeypatch.setattr(luseg.hardware, "cpu_flags", lambda: {"avx2"})
    assert native_bf16("cpu") is False
    monkeypatch.setattr(luseg.hardware, "cpu_flags", lambda: {"avx2", "amx_bf16"})
    assert native_bf16("cpu") is True
