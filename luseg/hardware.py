"""What the machine is and can do: the one hardware record every number is stored with.

`machine(device)` is that record (CPU model, relevant feature flags, microarchitecture where known, bf16
capability, cores, threads, host, and the GPU name / CUDA version when on a GPU). Bench rows store it
as their `hardware` field and a run's env.json stores it under `hardware` (and its top-level
`device_name`, `cpu_count`, `cpu_flags`, `threads` come from it). The fast inference path asks
`native_bf16` whether casting to bf16 pays.
"""

from __future__ import annotations

import os
import platform
import socket
from typing import Any

import torch

# The flags that decide which fast path a CPU gets (bf16 / int8 matrix units), in the order printed.
RELEVANT_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8")

# vendor, family, first model, last model -> microarchitecture, for the server CPUs this project meets.
# Family and model are the decimal `cpu family` / `model` of /proc/cpuinfo (written here in hex).
_MICROARCH_TABLE = """
GenuineIntel 0x06 0x55 0x55 Skylake-SP / Cascade Lake
GenuineIntel 0x06 0x6A 0x6C Ice Lake-SP
GenuineIntel 0x06 0x8F 0x8F Sapphire Rapids
GenuineIntel 0x06 0xCF 0xCF Emerald Rapids
GenuineIntel 0x06 0xAD 0xAE Granite Rapids
AuthenticAMD 0x17 0x00 0x2F Zen / Zen+
AuthenticAMD 0x17 0x30 0xFF Zen 2
AuthenticAMD 0x19 0x00 0x0F Zen 3
AuthenticAMD 0x19 0x10 0x1F Zen 4
AuthenticAMD 0x19 0x20 0x5F Zen 3
AuthenticAMD 0x19 0x60 0xAF Zen 4
AuthenticAMD 0x1A 0x00 0xFF Zen 5
"""
_MICROARCH = [
    (vendor, int(family, 16), int(first, 16), int(last, 16), " ".join(name))
    for vendor, family, first, last, *name in (line.split() for line in _MICROARCH_TABLE.strip().splitlines())
]


def _cpuinfo() -> dict[str, str]:
    """The first processor's `key: value` lines of /proc/cpuinfo (empty where that file does not exist)."""
    info: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    if info:
                        break
                    continue
                key, _, value = line.partition(":")
                info.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return info


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where that file does not exist)."""
    return set(_cpuinfo().get("flags", "").split())


def cpu_features() -> list[str]:
    """The relevant flags (RELEVANT_FLAGS) this CPU has, e.g. ['avx2'] or ['avx2', 'avx512f', 'avx512_vnni']."""
    flags = cpu_flags()
    return [f for f in RELEVANT_FLAGS if f in flags]


def native_bf16(device: torch.device | str = "cpu") -> bool:
    """True where bf16 matrix work is native: a CUDA GPU with bf16, or a CPU with AMX-bf16 / AVX512-bf16."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    caps = getattr(torch.cpu, "get_capabilities", dict)()
    if caps:
        return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def cpu_name() -> str:
    """The CPU's model name (e.g. 'Intel(R) Xeon(R) Platinum 8480+'), else what `platform` knows."""
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()


def microarchitecture() -> str | None:
    """The CPU's microarchitecture (e.g. 'Sapphire Rapids', 'Zen 2') where `_MICROARCH` knows it, else None."""
    info = _cpuinfo()
    try:
        family, model = int(info["cpu family"]), int(info["model"])
    except (KeyError, ValueError):
        return None
    vendor = info.get("vendor_id")
    for v, fam, first, last, name in _MICROARCH:
        if v == vendor and fam == family and first <= model <= last:
            return name
    return None


def machine(device: torch.device | str = "cpu") -> dict[str, Any]:
    """The one hardware record (module doc) of this process running on `device`."""
    device = torch.device(device)
    caps = getattr(torch.cpu, "get_capabilities", dict)()
    cuda = device.type == "cuda"
    return {
        "cpu": cpu_name(),
        "cpu_microarch": microarchitecture(),
        "cpu_flags": cpu_features(),
        "cpu_cores": os.cpu_count(),
        "physical_cores": caps.get("num_physical_cores"),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_amx_bf16": caps.get("amx_bf16"),
        "cpu_avx512_bf16": caps.get("avx512_bf16"),
        "threads": torch.get_num_threads(),
        "cuda": torch.version.cuda if cuda else None,
        "gpu": torch.cuda.get_device_name(device) if cuda else None,
        "gpu_capability": ".".join(map(str, torch.cuda.get_device_capability(device))) if cuda else None,
        "bf16_native": native_bf16(device),
        "host": socket.gethostname(),
    }
