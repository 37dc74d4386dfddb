"""Per-pixel labels from the rendered geometry.

A pixel takes the class of the surface point its ray hits, looked up in label layers baked into the terrain at
stamp time, so labels and depth come from one geometry: positive (2) where the point belongs to a rock whose
exposed height >= clearance; negative (1) inside the rim crest of a crater whose rim-to-floor depth >= clearance;
positive wins over negative; sky and everything else background (0). Shadows are no class: a shadowed point keeps
its surface's label. The margins are bilinear (sub-texel boundaries; looked up only near class boundaries, where
they can differ from the nearest texel's class), instance ids nearest.

The clearance is one value in the simulator parameters (`labels.clearance_m`, overridden by `--clearance-m`):
this module reads it (`clearance`) and applies it (`positive_rock`, `hazardous_crater`) when the terrain's label
layers are baked, and writes the rule into every frame's metadata (`rule_record`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from data_tools.sim.render import Geometry
from data_tools.sim.terrain import Terrain, remap_points

BACKGROUND, NEGATIVE, POSITIVE = 0, 1, 2


def clearance(params: Mapping[str, Any]) -> float:
    """The obstacle clearance (m) of a family's resolved parameters: h_pos = d_neg."""
    return float(params["labels"]["clearance_m"])


def positive_rock(exposed_height: np.ndarray, clearance_m: float) -> np.ndarray:
    """Rocks whose exposed height above the surrounding ground reaches the clearance are positive obstacles."""
    return np.asarray(exposed_height) >= clearance_m


def hazardous_crater(depth: np.ndarray, clearance_m: float) -> np.ndarray:
    """Craters whose rim-to-floor depth reaches the clearance are negative obstacles (inside the rim crest)."""
    return np.asarray(depth) >= clearance_m


def rule_record(params: Mapping[str, Any], class_pixels: np.ndarray) -> dict:
    """The label rule as a frame's metadata records it: the clearance used and the class pixel counts."""
    return {
        "clearance_m": clearance(params),
        "positive": "rock surface, exposed height above the ring median >= clearance",
        "negative": "inside the rim crest (r/R <= 1) of a crater with rim-to-floor depth >= clearance",
        "priority": "positive > negative > background; sky and shadow are background",
        "class_pixels": [int(c) for c in class_pixels],
    }


def label_frame(geom: Geometry, terrain: Terrain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Label image uint8 (H, W) and, per valid pixel, the rock id and crater id under it (0 = none)."""
    h, w = geom.shape
    n = geom.index.size
    cls = np.zeros(n, np.uint8)
    rock = np.zeros(n, np.int32)
    crater = np.zeros(n, np.int32)
    fine = np.flatnonzero(geom.in_fine)
    if terrain.labels is not None and fine.size:
        if fine.size == n:  # every point on the fine tile (most frames): slices, not gathers
            fine = slice(None)
        pts = geom.points[fine]
        tile = terrain.fine
        mx, my = tile.pixel(pts[:, 0], pts[:, 1])
        ix = np.clip(np.floor(mx + 0.5).astype(np.int64), 0, tile.size - 1)
        iy = np.clip(np.floor(my + 0.5).astype(np.int64), 0, tile.size - 1)
        flat = iy * tile.size + ix
        cls_map, edge_map = terrain.label_maps()
        c = cls_map.reshape(-1).take(flat)
        # Near class boundaries only: the exact rule on bilinear margins (sub-texel outlines).
        edge = np.flatnonzero(edge_map.reshape(-1).take(flat))
        if edge.size:
            m = remap_points(terrain.labels, mx[edge], my[edge])
            c[edge] = np.where(m[:, 0] > 0, POSITIVE, np.where(m[:, 1] > 0, NEGATIVE, BACKGROUND))
        cls[fine] = c
        if terrain.rock_id is not None:
            rock[fine] = terrain.rock_id.reshape(-1).take(flat)
        if terrain.crater_id is not None:
            crater[fine] = terrain.crater_id.reshape(-1).take(flat)
    label = np.zeros(h * w, np.uint8)
    label[geom.index] = cls
    return label.reshape(h, w), rock, crater


ROCK_COLUMNS = ("id", "pixels", "labelled_pixels", "x_m", "y_m", "diameter_m", "exposed_height_m", "positive")
CRATER_COLUMNS = (
    "id",
    "pixels",
    "labelled_pixels",
    "x_m",
    "y_m",
    "diameter_m",
    "depth_m",
    "sigma_over_d",
    "hazard",
)


def visible_instances(terrain: Terrain, cls: np.ndarray, rock: np.ndarray, crater: np.ndarray) -> dict:
    """Crater / rock instances seen in the frame, as compact tables {columns, rows}: position, size, rim-to-floor
    depth or exposed height, whether they are obstacles, pixels seen and pixels labelled."""
    out = {}
    for kind, ids, label, table, columns, extra in (
        (
            "craters",
            crater,
            NEGATIVE,
            terrain.craters,
            CRATER_COLUMNS,
            ("diameter", "depth", "sigma_over_d", "hazard"),
        ),
        ("rocks", rock, POSITIVE, terrain.rocks, ROCK_COLUMNS, ("diameter", "exposed_height", "positive")),
    ):
        rows = []
        if table and ids.size and ids.max() > 0:
            count = np.bincount(ids)
            hit = np.bincount(ids[cls == label], minlength=count.size)
            seen = np.flatnonzero(count[1:]) + 1
            k = seen - 1
            cols = [
                seen.tolist(),
                count[seen].tolist(),
                hit[seen].tolist(),
                np.round(table["x"][k], 3).tolist(),
                np.round(table["y"][k], 3).tolist(),
            ]
            for key in extra:
                v = table[key][k]
                cols.append(
                    v.astype(bool).tolist() if v.dtype == bool else np.round(v.astype(float), 4).tolist()
                )
            rows = [list(r) for r in zip(*cols)]
        out[kind] = {"columns": list(columns), "rows": rows}
    return out
