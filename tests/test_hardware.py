"""luseg.hardware: the one hardware record (CPU name, flags, microarchitecture, bf16) of bench rows and env.json."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import luseg.hardware
from luseg.hardware import cpu_features, cpu_flags, cpu_name, machine, microarchitecture, native_bf16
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


def test_machine_is_the_one_record_of_bench_rows_and_env_json():
    record = machine("cpu")
    assert record["cpu"] == cpu_name() and record["cpu_flags"] == cpu_features()
    assert record["threads"] == torch.get_num_threads() and record["cpu_cores"] >= 1
    assert record["gpu"] is None and record["cuda"] is None and record["bf16_native"] == native_bf16("cpu")
    env = environment(torch.device("cpu"))
    assert {k: v for k, v in env["hardware"].items() if k != "threads"} == {
        k: v for k, v in record.items() if k != "threads"
    }
    assert (env["device_name"], env["cpu_count"], env["cpu_flags"], env["host"]) == (
        record["cpu"],
        record["cpu_cores"],
        record["cpu_flags"],
        record["host"],
    )


@pytest.mark.parametrize(
    "info, expected",
    [
        ({"vendor_id": "AuthenticAMD", "cpu family": "23", "model": "49"}, "Zen 2"),
        ({"vendor_id": "AuthenticAMD", "cpu family": "25", "model": "17"}, "Zen 4"),
        ({"vendor_id": "GenuineIntel", "cpu family": "6", "model": "143"}, "Sapphire Rapids"),
        ({"vendor_id": "GenuineIntel", "cpu family": "6", "model": "1"}, None),
        ({}, None),
    ],
)
def test_microarchitecture_from_family_and_model(monkeypatch, info, expected):
    monkeypatch.setattr(luseg.hardware, "_cpuinfo", lambda: info)
    assert microarchitecture() == expected
