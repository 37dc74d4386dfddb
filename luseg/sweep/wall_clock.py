"""How long `luseg reproduce` took for a runs folder: `<runs-root>/reproduce-<profile>.jsonl`.

`luseg reproduce` (local launcher) appends one line per invocation, just before its report step:
`started` and `ended` (UTC, ISO 8601), `seconds`, `exit_code` of the sweeps (130: stopped by Ctrl-C or
a signal, 1: failed), `finished_at_start` and `finished_at_end` (finished runs in the folder: 0 at the
start means an empty folder, as on a fresh clone), `jobs`, `machine` (`luseg.hardware.machine`) and
`load_avg_1m` at the end. One `write` of one line in append mode, so two `luseg reproduce` sharing the folder never
interleave their lines; a line cut by a crash is skipped when read.

`wall_time_line` states the clock time the folder's work took: overlapping invocations (two processes
sharing the folder) are merged, so it is never the sum of both; it says how many invocations it spans,
whether the first started from an empty folder, and the machine, so a reader can tell a clean timing
from one stitched together over resumes. A rerun that found every run finished (it only rebuilt the
tables) is left out, so rebuilding gives the same tables; the time of a rerun that only re-measured
the bench is left out with it.
"""

from __future__ import annotations

import datetime
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

SCHEMA = "luseg.reproduce_time/1"


def path_for(runs_root: Path, profile: str) -> Path:
    return Path(runs_root) / f"reproduce-{profile}.jsonl"


def finished_runs(runs_root: Path) -> int:
    """Finished run folders under `runs_root` (a run linked into several sweep folders counts once)."""
    return len({p.parent.resolve() for p in Path(runs_root).glob("*/*/DONE")})


def _iso(t: float) -> str:
    return datetime.datetime.fromtimestamp(t, datetime.UTC).isoformat(timespec="seconds")


def record(
    runs_root: Path, profile: str, *, started: float, exit_code: int, jobs: int, finished_at_start: int
) -> Path:
    """Append this invocation's line (`started`: its `time.time()` at the start); returns the file."""
    from luseg.hardware import machine

    ended = time.time()
    line = {
        "schema": SCHEMA, "profile": profile, "started": _iso(started), "ended": _iso(ended),
        "seconds": round(ended - started, 1), "exit_code": int(exit_code), "finished_at_start": finished_at_start,
        "finished_at_end": finished_runs(runs_root),
        "jobs": jobs, "machine": machine(), "load_avg_1m": round(os.getloadavg()[0], 2),
    }  # fmt: skip
    path = path_for(runs_root, profile)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(line, sort_keys=True) + "\n")
    return path


def load(runs_root: Path, profile: str) -> list[dict[str, Any]]:
    """The invocations recorded for `profile`, oldest first; lines that do not parse are left out."""
    path = path_for(runs_root, profile)
    if not path.is_file():
        return []
    out = []
    for text in path.read_text(encoding="utf-8").splitlines():
        try:
            line = json.loads(text)
            line["_start"] = datetime.datetime.fromisoformat(line["started"]).timestamp()
            line["_end"] = line["_start"] + float(line["seconds"])
        except (ValueError, KeyError, TypeError):
            continue
        if line.get("schema") == SCHEMA:
            out.append(line)
    return sorted(out, key=lambda r: r["_start"])


def _did_work(line: dict[str, Any]) -> bool:
    """False for a rerun that found every run finished and only rebuilt the tables: it would otherwise
    change the tables it rebuilds."""
    return line.get("exit_code") != 0 or line.get("finished_at_end") != line.get("finished_at_start")


def merged_seconds(lines: Sequence[dict[str, Any]]) -> float:
    """Seconds covered by the union of the invocations' [start, end] intervals."""
    total, end = 0.0, -float("inf")
    for line in sorted(lines, key=lambda r: r["_start"]):
        start, stop = line["_start"], line["_end"]
        if stop > end:
            total += stop - max(start, end)
            end = stop
    return total


def duration_text(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


def _machine_text(m: dict[str, Any]) -> str:
    if not m.get("cpu"):
        return "machine not recorded"
    arch = f" ({m['cpu_microarch']})" if m.get("cpu_microarch") else ""
    flags = " ".join(m.get("cpu_flags") or []) or "none of avx512/vnni/amx"
    cores = f", {m['cpu_cores']} CPUs" if m.get("cpu_cores") else ""
    gpu = f", {m['gpu']}" if m.get("gpu") else ""
    return f"{m['cpu']}{arch}, flags {flags}{cores}{gpu}"


def wall_time_line(runs_root: Path, profile: str) -> str | None:
    """The table line stating how long `luseg reproduce` took for these runs; None without a record."""
    lines = [line for line in load(runs_root, profile) if _did_work(line)]
    if not lines:
        return None
    first, last = lines[0], lines[-1]
    if len(lines) == 1:
        how = "one invocation"
    else:
        how = f"{len(lines)} invocations (resumed), {first['started'][:10]} to {last['ended'][:10]}"
    start = (
        "from an empty runs folder"
        if first.get("finished_at_start") == 0
        else f"the first starting with {first.get('finished_at_start')} finished runs"
    )
    machines = sorted({_machine_text(line.get("machine") or {}) for line in lines})
    jobs = sorted({int(line.get("jobs") or 1) for line in lines})
    code = last.get("exit_code")
    state = "" if code == 0 else f"; not finished: the last invocation exited with {code}"
    return (
        f"- Wall time (`luseg reproduce`: data, training and bench, up to this report): "
        f"**{duration_text(merged_seconds(lines))}**, {how}, {start}; {'; '.join(machines)}; "
        f"{'/'.join(map(str, jobs))} training processes side by side{state}."
    )
