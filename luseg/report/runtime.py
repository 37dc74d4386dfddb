"""Table V: inference runtime, one row per `luseg bench` row (method, size, batch, precision, device).

Rows come from the bench files (`luseg.report.bench_rows`): this profile's file under the runs folder,
and every row under `<out>/bench/` (e.g. GPU rows, paper settings). The speed-up of a row is against
the fp32 row of the same bench setting (file, model, device, size, batch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from luseg.report.bench_rows import BenchRow
from luseg.report.contents import TITLES
from luseg.report.table import Column, Table, num, number_column, text_column, to_float

GPU_ROWS = "rows measured on CUDA are marked by their device"
NO_GPU = "no GPU numbers exist yet: every row here was measured on a CPU"
BUSY_NEIGHBOUR_CPUS = 0.25  # other processes using a quarter of a CPU on average while a row was timed
PROTOCOL = (
    "- Protocol: as `luseg bench` records it (median and p90 over timed runs after warm-up; images/s = "
    "batch × 1000 / median ms); compare rows of one device only, and CPU numbers taken while other work "
    "runs on the machine are noisy."
)
NAMES = ["method", "model", "profile", "height", "width", "batch", "precision", "channels_last", "device",
         "hardware", "median_ms", "p90_ms", "speedup_vs_fp32", "images_per_s", "params", "gmacs", "source"]  # fmt: skip
COLUMNS = [
    text_column("Method", "method"),
    text_column("Model", "model"),
    text_column("Profile", "profile"),
    Column("Input H×W", lambda r: "n/a" if r["height"] is None else f"{r['height']}×{r['width']}"),
    Column("Batch", lambda r: str(r["batch"])),
    text_column("Precision", "precision"),
    text_column("channels_last", "channels_last"),
    text_column("Device", "device"),
    text_column("Hardware", "hardware"),
    number_column("Median ms", "median_ms"),
    number_column("p90 ms", "p90_ms"),
    Column(
        "Speed-up vs fp32",
        lambda r: "n/a" if r["speedup_vs_fp32"] is None else f"{num(r['speedup_vs_fp32'])}×",
    ),
    number_column("Images/s", "images_per_s", ".1f"),
    Column("Params (M)", lambda r: num(None if r["params"] is None else to_float(r["params"]) / 1e6)),
    number_column("GMACs", "gmacs"),
    text_column("Source", "source"),
]


def _setting(b: BenchRow) -> tuple:
    """The rows of one `luseg bench` setting, whose fp32 row is the reference."""
    return b.source, b.model, b.device, b.size or (), b.batch


def _precision(row: dict) -> str | None:
    """The row's precision; a `fast` row also names the form it ran (`luseg.inference.choice`: measured,
    cached or forced), an int8 row what it kept in fp32 (`luseg bench --int8-fp32`)."""
    if row.get("fast_form"):
        return f"{row.get('precision')} ({row['fast_form']}, {row.get('fast_form_why') or 'n/a'})"
    int8 = row.get("int8")
    if not isinstance(int8, dict):
        return row.get("precision")
    parts = int8.get("fp32_parts") or []
    return f"{row.get('precision')} ({'fp32: ' + ', '.join(parts) if parts else 'all int8'})"


def runtime_table(
    profile: str, bench: Sequence[BenchRow], files: Sequence[tuple[str, Path]], timestamp: str | None
) -> Table:
    fp32 = {_setting(b): float(b.row["median_ms"]) for b in bench if b.row.get("precision") == "fp32"}
    records = []
    for b in bench:
        r, size = b.row, b.size
        median = float(r["median_ms"])
        reference = fp32.get(_setting(b))
        records.append({
            "method": b.label(), "model": b.model, "profile": r.get("profile") or None,
            "height": size[0] if size else None, "width": size[1] if size else None, "batch": b.batch,
            "precision": _precision(r), "channels_last": bool(r.get("channels_last")), "device": b.device,
            "hardware": b.hardware(), "median_ms": median, "p90_ms": to_float(r.get("p90_ms")),
            "speedup_vs_fp32": reference / median if reference is not None and median > 0 else None,
            "images_per_s": b.batch * 1000.0 / median if median > 0 else math.nan,
            "params": r.get("params"), "gmacs": to_float(r.get("gmacs")), "source": b.source,
        })  # fmt: skip
    gpu = any(b.device.startswith("cuda") for b in bench)
    devices = sorted({f"{b.device}: {b.hardware()}" for b in bench})
    header = [
        f"- Profile: {profile}",
        f"- Source: `luseg bench` JSON files: {', '.join(label for label, _ in files) or 'none found'}",
        f"- Devices: {'; '.join(devices) or 'none'}",
        "- GPU: " + (GPU_ROWS if gpu else NO_GPU),
        f"- Date: {timestamp or _bench_date(bench)}",
        PROTOCOL,
        *_busy_line(bench),
    ]
    empty = (
        "No bench rows yet: run `luseg sweep experiments/sweeps/runtime.yaml --profile "
        f"{profile}` (it calls `luseg bench ... --json`), or put `luseg bench --json` files under reports/bench/."
    )
    return Table.of(
        "runtime",
        TITLES["runtime"],
        header,
        NAMES,
        records,
        columns=list(COLUMNS),
        empty_text=None if bench else empty,
    )


def _busy_line(bench: Sequence[BenchRow]) -> list[str]:
    """A line naming the rows timed on a busy machine.

    A row's `neighbour_cpus` (what other processes used while it was timed, recorded by `luseg bench`)
    above BUSY_NEIGHBOUR_CPUS counts as busy. Older rows have only the 1-minute load average before and
    after the row; there a load above the CPU count counts, though it may still remember earlier work.
    """
    busy = []
    for b in bench:
        cpus = (b.row.get("hardware") or {}).get("cpu_cores") or 0
        name = f"{b.label()} {b.row.get('precision')}"
        neighbours = b.row.get("neighbour_cpus")
        load = b.row.get("load_avg_1m") or []
        if neighbours is not None:
            if float(neighbours) > BUSY_NEIGHBOUR_CPUS:
                busy.append(f"{name} (other processes used {float(neighbours):.2f} of {cpus or '?'} CPUs)")
        elif load and cpus and max(float(v) for v in load) > cpus:
            busy.append(f"{name} (1-minute load {max(float(v) for v in load):.1f} on {cpus} CPUs)")
    if not busy:
        return []
    return [f"- Busy machine: these rows were timed while other work ran beside them, so they are slower than a "
            f"quiet machine's: {'; '.join(busy)}"]  # fmt: skip


def _bench_date(rows: Sequence[BenchRow]) -> str:
    dates = sorted({str(b.row.get("date") or b.row.get("timestamp") or "")[:10] for b in rows} - {""})
    if not dates:
        return "not recorded in the bench rows"
    return dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}"
