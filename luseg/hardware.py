"""What the machine can do: the CPU's name and feature flags, and whether bf16 matrix work is native.

Used by the fast inference path (which casts to bf16 only where it is native), the benchmark rows and
a run's env.json, so every number says which hardware produced it.
"""

from __future__ import annotations

import platform

import torch


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where that file does not exist)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


# The flags that decide which fast path a CPU gets (bf16 / int8 matrix units), in the order printed.
RELEVANT_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8")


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
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
