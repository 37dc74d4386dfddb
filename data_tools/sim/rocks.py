"""Rocks: size-frequency models, irregular partly buried shapes, clustering on fresh ejecta, stamping
(the label rule is in data_tools/sim/labels.py).

Each rock is a heightfield bump (no overhangs): an elliptical outline perturbed by low harmonics, a steep-sided
dome z = H (1 - ρ²)^p cut by a few random planes (flat faces with sharp edges, so terminators are sharp), seated
on the lowest bare ground under its footprint minus a burial depth. Its exposed height above the surrounding
ground (median of the ring 1.0-1.5 footprint radii) decides whether it is a positive obstacle. Rocks too small to
ever reach the clearance are stamped in bulk from a few templates.
"""

from __future__ import annotations

import cv2
import numpy as np

from data_tools.sim.craters import sample_power_law
from data_tools.sim.labels import positive_rock

POWER_LAWS = {  # N(>D) = c D^-b per m², D in m (synthterrain rock/functions.py)
    "viper": (3e-4, 2.482),
    "haworth": (2e-3, 2.6607),
    "intercrater": (1e-4, 1.75457),
}
SMALL_CLASSES = 4  # templates for the bulk-stamped small rocks


def _golombek_sizes(
    k: float, d_min: float, d_max: float, area: float, rng: np.random.Generator
) -> np.ndarray:
    """Golombek & Rapp 1997: cumulative area fraction F(D) = k exp(-q D), q = 1.79 + 0.152 / k.

    Number density n(D) = 4 k q exp(-q D) / (π D²); N(>D) integrated numerically on a log grid and inverted.
    """
    q = 1.79 + 0.152 / k
    d = np.geomspace(d_min, d_max, 2000)
    n_d = 4.0 * k * q * np.exp(-q * d) / (np.pi * d * d)
    seg = 0.5 * (n_d[1:] + n_d[:-1]) * np.diff(d)
    cum = np.concatenate([[0.0], np.cumsum(seg)])  # number with D in [d_min, d]
    total = cum[-1] * area
    count = rng.poisson(total)
    u = rng.random(count) * cum[-1]
    return np.sort(np.interp(u, cum, d))[::-1]


def sample_sizes(
    params: dict, d_min: float, d_max: float, area: float, rng: np.random.Generator
) -> np.ndarray:
    """Rock diameters on [d_min, d_max] over `area` m² from the configured model, descending."""
    model = params["model"]
    scale = float(params.get("density_scale", 1.0))
    if model == "golombek":
        return _golombek_sizes(float(params["golombek_k"]), d_min, d_max, area * scale, rng)
    if model not in POWER_LAWS:
        raise ValueError(f"unknown rock model {model!r} (known: golombek, {', '.join(POWER_LAWS)})")
    c, b = POWER_LAWS[model]
    return sample_power_law(c * scale, b, d_min, d_max, area, rng)


def cluster_positions(cx: float, cy: float, radius: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Ejecta cluster around a fresh crater: density ∝ exp(-d / 0.7 R) on 0.9-2 R, ~5 % inside."""
    inner = rng.random(n) < 0.05
    u = rng.random(n)
    lam = 0.7 * radius
    lo, hi = np.exp(-0.9 * radius / lam), np.exp(-2.0 * radius / lam)
    d = -lam * np.log(lo - u * (lo - hi))
    d = np.where(inner, radius * 0.85 * np.sqrt(rng.random(n)), d)
    a = rng.uniform(0, 2 * np.pi, n)
    return np.stack([cx + d * np.cos(a), cy + d * np.sin(a)], 1)


def rock_table(diameters: np.ndarray, xy: np.ndarray, params: dict, rng: np.random.Generator) -> dict:
    """Per-rock shape parameters (axis ratios after Fujiwara-like fragments, burial, facets, albedo)."""
    n = len(diameters)
    hr = params["height_ratio"]
    bu = params["burial"]
    ar = params["axis_ratio"]
    af = params["albedo_factor"]
    return {
        "x": xy[:, 0].astype(np.float64),
        "y": xy[:, 1].astype(np.float64),
        "diameter": diameters.astype(np.float64),
        "axis_ratio": rng.uniform(ar[0], ar[1], n),
        "angle": rng.uniform(0, np.pi, n),
        "shape_height": diameters * rng.uniform(hr[0], hr[1], n),
        "power": rng.uniform(0.25, 0.6, n),
        "burial": rng.uniform(bu[0], bu[1], n),
        "harmonics": rng.normal(0.0, 0.07, (n, 3, 2)),
        "facet_seed": rng.integers(0, 2**31, n),
        "facets": np.ones(n, bool),
        "albedo_factor": rng.uniform(af[0], af[1], n),
    }


HARMONICS_K = (2, 3, 4)
LUT_SAMPLES = 512


def outline_luts(coef: np.ndarray) -> np.ndarray:
    """Outline radius factor 1 + Σ a_k cos kφ + b_k sin kφ (k = 2, 3, 4) of every rock over φ: (n, LUT_SAMPLES)."""
    phi = np.arange(LUT_SAMPLES) * (2 * np.pi / LUT_SAMPLES)
    mod = np.ones((len(coef), LUT_SAMPLES))
    for j, k in enumerate(HARMONICS_K):
        mod += coef[:, j, 0:1] * np.cos(k * phi)[None] + coef[:, j, 1:2] * np.sin(k * phi)[None]
    return mod.astype(np.float32)


def _shape(u: np.ndarray, v: np.ndarray, row: dict, i: int, lut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised radius ρ (1 on the outline) and unit-height shape z (< 0 outside the footprint)."""
    rho0, ang = cv2.cartToPolar(u, v)
    k = np.minimum((ang * np.float32(LUT_SAMPLES / (2 * np.pi))).astype(np.int32), LUT_SAMPLES - 1)
    rho = rho0 / lut[k]
    s = 1.0 - rho * rho
    p = float(row["power"][i])
    dome = np.sign(s) * np.abs(s) ** np.float32(p)
    if not row["facets"][i]:  # a plain dome (planted test rocks: exposed height known exactly)
        return rho, dome.astype(np.float32)
    frng = np.random.default_rng(int(row["facet_seed"][i]))
    nf = int(frng.integers(3, 9))
    beta = frng.uniform(0, 2 * np.pi, nf)
    slope = frng.uniform(0.3, 1.1, nf)
    off = frng.uniform(0.6, 1.1, nf)
    # Planes through the dome cut flat faces with sharp edges (angular fragments).
    facets = None
    for b, sl, o in zip(beta, slope, off):
        plane = np.float32(o) - np.float32(sl * np.cos(b)) * u - np.float32(sl * np.sin(b)) * v
        facets = plane if facets is None else np.minimum(facets, plane)
    lean = frng.uniform(-0.15, 0.15, 2)  # rocks rarely sit level
    top = (
        np.minimum(dome, facets + np.float32(0.3) * dome) + np.float32(lean[0]) * u + np.float32(lean[1]) * v
    )
    return rho, top.astype(np.float32)


def stamp(
    ground: np.ndarray,
    texel: float,
    origin: tuple[float, float],
    table: dict,
    clearance: float,
    elig_top: np.ndarray,
    other_top: np.ndarray,
    rock_id: np.ndarray,
    albedo_gain: np.ndarray | None = None,
    id_offset: int = 0,
) -> dict[str, np.ndarray]:
    """Stamp every rock (a Python loop; only rocks big enough to matter come here).

    ground: bare terrain the rocks are seated on (not modified). elig_top / other_top: running maximum surface of
    positive-eligible rocks / of ground + other rocks (updated in place). rock_id / albedo_gain: id and albedo
    factor of the topmost rock per texel (assigned, so overlaps never compound). Returns the per-rock exposed
    height and eligibility.
    """
    n = ground.shape[0]
    count = len(table["diameter"])
    exposed = np.zeros(count)
    luts = outline_luts(table["harmonics"])
    for i in range(count):
        a = 0.5 * table["diameter"][i]
        ext = 1.6 * a * 1.25
        x0, y0 = table["x"][i] - origin[0], table["y"][i] - origin[1]
        j0, j1 = max(int((x0 - ext) / texel), 0), min(int((x0 + ext) / texel) + 2, n)
        i0, i1 = max(int((y0 - ext) / texel), 0), min(int((y0 + ext) / texel) + 2, n)
        if j1 - j0 < 2 or i1 - i0 < 2:
            continue
        dx = ((np.arange(j0, j1, dtype=np.float32) + 0.5) * texel - x0)[None, :]
        dy = ((np.arange(i0, i1, dtype=np.float32) + 0.5) * texel - y0)[:, None]
        ca, sa = float(np.cos(table["angle"][i])), float(np.sin(table["angle"][i]))
        u = np.ascontiguousarray((dx * ca + dy * sa) * (1.0 / a), dtype=np.float32)
        v = np.ascontiguousarray((dy * ca - dx * sa) * (1.0 / (a * table["axis_ratio"][i])), dtype=np.float32)
        rho, z = _shape(u, v, table, i, luts[i])
        foot = rho <= 1.0
        if not foot.any():
            continue
        g = ground[i0:i1, j0:j1]
        h_shape = table["shape_height"][i]
        base = float(g[foot].min()) - table["burial"][i] * h_shape
        top = (base + h_shape * z).astype(np.float32)
        ring = (rho > 1.0) & (rho <= 1.5)
        ref = float(np.median(g[ring])) if ring.any() else float(np.median(g[foot]))
        exposed[i] = float(top[foot].max()) - ref
        surface = np.maximum(elig_top[i0:i1, j0:j1], other_top[i0:i1, j0:j1])
        mine = top > surface
        rock_id[i0:i1, j0:j1][mine] = id_offset + i + 1
        if albedo_gain is not None:
            albedo_gain[i0:i1, j0:j1][mine] = np.float32(table["albedo_factor"][i])
        target = elig_top if positive_rock(exposed[i], clearance) else other_top
        np.maximum(target[i0:i1, j0:j1], top, out=target[i0:i1, j0:j1])
    return {"exposed_height": exposed, "positive": positive_rock(exposed, clearance)}


def stamp_small(
    ground: np.ndarray,
    texel: float,
    origin: tuple[float, float],
    diameters: np.ndarray,
    xy: np.ndarray,
    rng: np.random.Generator,
    other_top: np.ndarray,
    albedo_gain: np.ndarray | None = None,
    albedo_factor: float = 1.3,
) -> None:
    """Bulk-stamp small rocks (never tall enough to be obstacles) from a few dome templates: no Python loop
    per rock. Heights are max-combined into `other_top` at texel-snapped positions."""
    if len(diameters) == 0:
        return
    n = ground.shape[0]
    edges = np.geomspace(diameters.min(), diameters.max() * 1.0001, SMALL_CLASSES + 1)
    cls = np.clip(np.searchsorted(edges, diameters, side="right") - 1, 0, SMALL_CLASSES - 1)
    col = np.clip(((xy[:, 0] - origin[0]) / texel).astype(np.int64), 0, n - 1)
    row = np.clip(((xy[:, 1] - origin[1]) / texel).astype(np.int64), 0, n - 1)
    burial = rng.uniform(0.1, 0.4, len(diameters))
    flat_top = other_top.reshape(-1)
    flat_gain = albedo_gain.reshape(-1) if albedo_gain is not None else None
    for c in range(SMALL_CLASSES):
        sel = np.nonzero(cls == c)[0]
        if sel.size == 0:
            continue
        d = float(np.sqrt(edges[c] * edges[c + 1]))
        half = max(int(np.ceil(0.5 * d / texel)), 1)
        off = np.arange(-half, half + 1)
        oy, ox = np.meshgrid(off, off, indexing="ij")
        rho2 = ((ox * texel) ** 2 + (oy * texel) ** 2) / (0.5 * d) ** 2
        keep = rho2 < 1.0
        tmpl = (0.45 * d * (1.0 - rho2[keep]) ** 0.4).astype(np.float32)
        r = row[sel, None] + oy[keep][None]
        q = col[sel, None] + ox[keep][None]
        ok = (r >= 0) & (r < n) & (q >= 0) & (q < n)
        base = ground[row[sel], col[sel]] - burial[sel] * 0.45 * d
        vals = (base[:, None] + tmpl[None]).astype(np.float32)
        lin = (r * n + q)[ok]
        np.maximum.at(flat_top, lin, vals[ok])
        if flat_gain is not None:
            above = vals[ok] > ground.reshape(-1)[lin]
            flat_gain[lin[above]] = np.float32(albedo_factor)
