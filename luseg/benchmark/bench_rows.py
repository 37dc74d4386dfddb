"""How `luseg bench` rows read: the speed-up column, the progress line of each row, the summary table."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any


def progress_line(row: Mapping[str, Any]) -> str:
    fast = row.get("fast")
    note = ""
    if fast:
        note = f"  [folded {fast['folded']} BN, {fast['norms_left']} left, {fast['dtype']}"
        note += (
            f", inference form of {', '.join(fast['inference_forms'])}" if fast.get("inference_forms") else ""
        )
        note += f", compiled in {fast['compile_s']:.0f} s" if fast.get("compiled") else ""
        note += "]"
    if row.get("fast_form"):
        note += f"  [{row['fast_form']}, {row['fast_form_why']}{_choice_text(row.get('fast_choice') or {})}]"
    if row.get("onnxruntime"):
        note += f"  [ONNX Runtime {row['onnxruntime']}{', int8 QDQ' if row.get('int8') else ''}]"
    return (
        f"  {row['model']} {row['precision']}: median {row['median_ms']:.1f} ms, p90 {row['p90_ms']:.1f} ms, "
        f"{row['throughput_img_s']:.2f} img/s, peak {row['peak_mem_mb']:.0f} MB{note}"
    )


def _choice_text(choice: Mapping[str, Any]) -> str:
    """': eager_fp32 6100 ms, ort_fp32 4800 ms, ...' from a row's `fast_choice` (empty when forced)."""
    medians = choice.get("median_ms") or {}
    text = ", ".join(f"{name} {ms:.0f} ms" for name, ms in sorted(medians.items(), key=lambda kv: kv[1]))
    left = ", ".join(f"{name} ({why})" for name, why in (choice.get("excluded") or {}).items())
    return (f": {text}" if text else "") + (f"; left out {left}" if left else "")


def add_speedups(rows: list[dict[str, Any]]) -> None:
    """`speedup_vs_fp32` = fp32 median / this median, against the fp32 row of the same model and shape."""
    base = {
        (r["model"], tuple(r["size"]), r["batch"]): r["median_ms"] for r in rows if r["precision"] == "fp32"
    }
    for r in rows:
        ref = base.get((r["model"], tuple(r["size"]), r["batch"]))
        r["speedup_vs_fp32"] = ref / r["median_ms"] if ref else None


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    head = (
        "model",
        "precision",
        "size",
        "batch",
        "median ms",
        "p90 ms",
        "img/s",
        "speed-up",
        "params",
        "GMACs",
        "peak MB",
    )
    lines = [head]
    for r in rows:
        speed = r.get("speedup_vs_fp32")
        lines.append(
            (
                r["model"], r["precision"], f"{r['size'][0]}x{r['size'][1]}", str(r["batch"]),
                f"{r['median_ms']:.1f}", f"{r['p90_ms']:.1f}", f"{r['throughput_img_s']:.2f}",
                f"{speed:.2f}x" if speed else "-", f"{r['params']:,}", f"{r['gmacs']:.1f}", f"{r['peak_mem_mb']:.0f}",
            )
        )  # fmt: skip
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    out = [
        "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(line, widths)))
        for line in lines
    ]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)
