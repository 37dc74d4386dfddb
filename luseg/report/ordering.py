"""How far our ordering of the rows agrees with the paper's: Kendall's τ-b over the rows both tables have.

This is a property of our proxy setup (simulated data, smaller inputs and budgets) that the report
states, not a target the runs are tuned to. With few rows τ is coarse: over n rows without ties it moves
in steps of 4 / (n (n − 1)), so each line says which values it could take.

- main, npo: the methods by mIoU (npo only when at least two of its rows match the paper's);
- per_scene: the methods by mIoU, one τ per scene;
- ablation: the paper's four rows (Depth only, RGB only, RGB+depth, RGB+depth+CDFM) and ours that
  answer the same question (`luseg.report.deltas.paper_ablation_rows`), by mIoU;
- runtime: the methods by fp32, batch-1 latency, one τ per device.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from luseg.report.published import paper_values
from luseg.report.table import Table, finite

Match = tuple[str, float, float]  # (row label, ours, the paper's)
PREFIX = "- Ordering agreement with the paper (a reported property of this proxy setup, not a target): "


def kendall_tau_b(x: Sequence[float], y: Sequence[float]) -> float:
    """Kendall's τ-b of two equally long sequences: (concordant − discordant pairs) / √((n0 − tx)(n0 − ty)),
    n0 = n (n − 1) / 2 and tx, ty the pairs tied in x, in y; NaN when either is constant or n < 2."""
    if len(x) != len(y):
        raise ValueError(f"kendall_tau_b: {len(x)} and {len(y)} values")
    concordant = discordant = tied_x = tied_y = 0
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            dx, dy = _sign(x[i] - x[j]), _sign(y[i] - y[j])
            tied_x += dx == 0
            tied_y += dy == 0
            concordant += dx * dy > 0
            discordant += dx * dy < 0
    pairs = len(x) * (len(x) - 1) // 2
    denominator = math.sqrt((pairs - tied_x) * (pairs - tied_y))
    return (concordant - discordant) / denominator if denominator > 0 else math.nan


def _sign(v: float) -> int:
    return (v > 0) - (v < 0)


def tau_values(n: int) -> list[float]:
    """The values τ can take over n rows without ties: (C − D) / n0 for C + D = n0."""
    pairs = n * (n - 1) // 2
    return [(2 * c - pairs) / pairs for c in range(pairs + 1)] if pairs else []


def tau_text(matches: Sequence[Match], what: str, with_values: bool = True) -> str:
    """'Kendall τ = 0.33 over 4 methods (n = 4: τ can only take the values ...)', n/a below two matches."""
    if len(matches) < 2:
        return f"n/a ({len(matches)} {what} in both tables; τ needs at least 2)"
    ours, paper = [m[1] for m in matches], [m[2] for m in matches]
    tau = kendall_tau_b(ours, paper)
    shown = f"{tau:.2f}" if finite(tau) else "n/a (one side has every row tied)"
    text = f"Kendall τ = {shown} over {len(matches)} {what}"
    return f"{text} ({possible_values(len(matches), _tied(matches))})" if with_values else text


def possible_values(n: int, tied: bool) -> str:
    """Which values τ could take over n rows: the steps without ties, or that ties put it in between."""
    values = ", ".join(f"{v:.2f}" for v in tau_values(n))
    return f"n = {n}: τ can only take the values {values}" + (
        "; with ties (τ-b), values in between" if tied else ""
    )


def _tied(matches: Sequence[Match]) -> bool:
    n = len(matches)
    return len({m[1] for m in matches}) < n or len({m[2] for m in matches}) < n


def _grouped_text(groups: Mapping[str, Sequence[Match]], what: str) -> str:
    """One τ per group (scene, device); the values each group size allows are said once, at the end."""
    if not groups:
        return tau_text([], what)
    parts = [f"{name}: {tau_text(m, what, with_values=False)}" for name, m in groups.items()]
    sizes = sorted({len(m) for m in groups.values() if len(m) >= 2})
    tied = {n: any(_tied(m) for m in groups.values() if len(m) == n) for n in sizes}
    ranges = "; ".join(possible_values(n, tied[n]) for n in sizes)
    return "; ".join(parts) + (f" ({ranges})" if ranges else "")


def match(ours: Mapping[str, float], paper: Mapping[str, float]) -> list[Match]:
    """The rows with a finite value on both sides, in the paper's order."""
    return [(label, float(ours[label]), float(v)) for label, v in paper.items()
            if label in ours and finite(ours[label])]  # fmt: skip


def _frame_values(table: Table, key: str, **where: object) -> dict[str, float]:
    """Our value `key` per method (the first row of each label) among the frame rows matching `where`."""
    out: dict[str, float] = {}
    for record in table.frame.to_dict("records"):
        if all(record.get(k) == v for k, v in where.items()):
            out.setdefault(str(record["method"]), record[key])
    return out


def paper_column(table: str, column: str, block: str | None = None) -> dict[str, float]:
    return {label: v[column] for label, v in paper_values(table, block).items()}


def ordering_line(
    name: str, table: Table, ablation_rows: Mapping[str, str] | None = None, block: str = "LunarSeg"
) -> str | None:
    """The table's diagnostic line (None: npo with fewer than two rows matching the paper's)."""
    if name in ("main", "npo"):
        matches = match(_frame_values(table, "mIoU_mean"), paper_column(name, "mIoU"))
        if name == "npo" and len(matches) < 2:
            return None
        return PREFIX + tau_text(matches, "methods") + ", by mIoU."
    if name == "per_scene":
        return PREFIX + _per_scene_text(table)
    if name == "ablation":
        ours = _frame_values(table, "mIoU_mean")
        by_paper = {paper: ours[label] for paper, label in (ablation_rows or {}).items() if label in ours}
        matches = match(by_paper, paper_column("ablation", "mIoU", block))
        return PREFIX + tau_text(matches, "rows") + f", by mIoU, against the paper's {block} block."
    if name == "runtime":
        return PREFIX + _runtime_text(table)
    raise ValueError(f"no ordering line for table {name!r}")


def _per_scene_text(table: Table) -> str:
    scenes = list(dict.fromkeys(table.frame["scene"])) if "scene" in table.frame else []
    paper = paper_values("per_scene")
    groups = {}
    for scene in scenes:
        column = {label: v[f"{scene}_mIoU"] for label, v in paper.items() if f"{scene}_mIoU" in v}
        if column:
            groups[scene] = match(_frame_values(table, "mIoU_mean", scene=scene), column)
    return _grouped_text(groups, "methods") + ", by mIoU within each scene."


def _runtime_text(table: Table) -> str:
    devices = sorted({str(d) for d in table.frame["device"]}) if "device" in table.frame else []
    paper = paper_column("runtime", "runtime_ms")
    groups = {
        device: match(_frame_values(table, "median_ms", precision="fp32", batch=1, device=device), paper)
        for device in devices
    }
    return _grouped_text(groups, "methods") + ", by fp32 batch-1 median latency."
