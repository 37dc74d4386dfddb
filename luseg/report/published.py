"""The paper's published numbers, shown under each table in a separate, clearly labelled block.

Only what the specs give (luseg.md §0, §5.3, §6; baselines.md §1.8) is printed, in percent; a number
the specs do not give is printed as "not given in spec", never guessed. These numbers come from the
real LunarSeg and NPO releases, so they are for comparison only, not produced by the runs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from luseg.report.table import markdown_table

NOT_GIVEN = "not given in spec"

PUBLISHED: dict[str, dict[str, Any]] = {
    "main": {
        "title": "LuSeg paper (Jiao et al., IROS 2025), Table I: the real LunarSeg test split (LESS renders), "
        "not LunarSeg-sim, so the numbers are not comparable one to one",
        "source": "specs/luseg.md §0, §5.3, §11.5 (mIoU = mean of the two obstacle IoUs: (88.35 + 97.23) / 2)",
        "rows": {"LuSeg": {"iou_negative": 88.35, "iou_positive": 97.23, "mIoU": 92.79}},
    },
    "per_scene": {
        "title": "LuSeg paper, Table II (per scene)",
        "source": "specs/luseg.md, specs/baselines.md: no per-scene number is given",
        "rows": {},
    },
    "npo": {
        "title": "Published numbers on NPO",
        "source": "specs/baselines.md §1.8: PapersWithCode lists InconSeg mIoU 83.88 on NPO (averaging "
        "not stated there, so it may include background)",
        "rows": {"InconSeg": {"mIoU": 83.88}},
    },
    "ablation": {
        "title": "LuSeg paper, Table IV (ablation)",
        "source": "specs/luseg.md: no ablation number is given",
        "rows": {},
    },
    "runtime": {
        "title": "LuSeg paper, Table V (runtime)",
        "source": "specs/luseg.md §0, §6: LuSeg ≈ 57 Hz ≈ 17.5 ms per frame, batch 1, forward pass only; the GPU "
        "and the input size (640×480 or 512×288) are not recorded",
        "rows": {"LuSeg": {"fps": "≈ 57", "ms": "≈ 17.5", "device": NOT_GIVEN, "size": NOT_GIVEN}},
    },
}
# Methods of Table V the paper gives no runtime for.
_RUNTIME_NOT_GIVEN = ("PotCrackSeg", "CLFT", "InconSeg")


def published_block(table: str, labels: Sequence[str], metrics: Sequence[tuple[str, str]]) -> list[str]:
    """The block's lines: a row per published method and per row label of ours, the given metrics only."""
    spec = PUBLISHED[table]
    lines = ["## Published numbers (for comparison; not produced by these runs)", "",
             f"{spec['title']}. Source: {spec['source']}.", ""]  # fmt: skip
    if table == "runtime":
        rows = [[label, v.get("size", NOT_GIVEN), v.get("device", NOT_GIVEN), v.get("ms", NOT_GIVEN),
                 v.get("fps", NOT_GIVEN)] for label, v in spec["rows"].items()]  # fmt: skip
        rows += [[m, NOT_GIVEN, NOT_GIVEN, NOT_GIVEN, NOT_GIVEN] for m in _RUNTIME_NOT_GIVEN]
        lines.append(markdown_table(["Method", "Input", "Device", "ms / frame", "Hz"], rows).rstrip("\n"))
        return lines
    if not spec["rows"]:
        lines.append(f"Every number of this table: {NOT_GIVEN}.")
        return lines
    given = [(k, label) for k, label in metrics if any(k in v for v in spec["rows"].values())]
    absent = [label for k, label in metrics if (k, label) not in given]
    names = list(dict.fromkeys([*spec["rows"], *labels]))
    rows = [[n, *(_paper(spec["rows"].get(n, {}), k) for k, _ in given)] for n in names]
    lines.append(markdown_table(["Method", *(label for _, label in given)], rows).rstrip("\n"))
    if absent:
        lines += ["", f"{', '.join(absent)}: {NOT_GIVEN} for any method."]
    return lines


def _paper(values: Mapping[str, Any], key: str) -> str:
    return f"{values[key]:.2f}" if key in values else NOT_GIVEN
