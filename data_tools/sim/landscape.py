"""Build one terrain of a scene family: relief, craters, rocks, albedo, sun.

Every random choice comes from a generator seeded by (run seed, terrain index, stream) with numpy SeedSequence,
so a terrain is the same whichever worker builds it and whatever else was built before. Objects are placed both
by their size-frequency distributions over the whole fine tile and, in addition, in the rover's field of view
(at equilibrium densities too few craters fall in the near field to give useful
negative-class pixel fractions).
"""

from __future__ import annotations

import cv2
import numpy as np

from data_tools.sim import craters, labels, rocks
from data_tools.sim import rocks as rocks_mod
from data_tools.sim.scenes import draw, draw_int
from data_tools.sim.terrain import Terrain, Tile, albedo_map, detail_texture, edge_taper, relief
from data_tools.sim.trajectory import plan_path

STREAMS = {
    "params": 0,
    "coarse": 1,
    "fine": 2,
    "albedo": 3,
    "craters": 4,
    "rocks": 5,
    "path": 6,
    "sun": 7,
    "sensor": 8,
    "detail": 9,
    "small_rocks": 10,
}
VIEW_RANGE = (3.0, 18.0)  # m ahead of the rover origin where view-biased objects go
VIEW_BEARING = np.radians(38.0)


def rng_for(seed: int, terrain: int, stream: str, frame: int | None = None) -> np.random.Generator:
    """Independent generator per (seed, terrain, [frame], stream): no dependence on scheduling."""
    key = [int(seed), int(terrain), STREAMS[stream]]
    if frame is not None:
        key.append(int(frame))
    return np.random.default_rng(np.random.SeedSequence(key))


def _view_points(path: dict, n: int, rng: np.random.Generator, r_range=VIEW_RANGE) -> np.ndarray:
    """Points in the camera's view from random positions along the path."""
    k = rng.integers(0, len(path["x"]), n)
    r = rng.uniform(r_range[0], r_range[1], n)
    b = path["yaw"][k] + rng.uniform(-VIEW_BEARING, VIEW_BEARING, n)
    return np.stack([path["x"][k] + r * np.cos(b), path["y"][k] + r * np.sin(b)], 1)


def _path_distance(path: dict, xy: np.ndarray) -> np.ndarray:
    """Distance from each point to the densified path polyline (extended 2 m past its end)."""
    x, y = path["x"], path["y"]
    ex = x[-1] + 2.0 * np.cos(path["yaw"][-1])
    ey = y[-1] + 2.0 * np.sin(path["yaw"][-1])
    px = np.concatenate([x, np.linspace(x[-1], ex, 20)])
    py = np.concatenate([y, np.linspace(y[-1], ey, 20)])
    if len(xy) == 0:
        return np.zeros(0)
    d2 = (xy[:, 0:1] - px[None]) ** 2 + (xy[:, 1:2] - py[None]) ** 2
    return np.sqrt(d2.min(1))


def _inside(xy: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (xy[:, 0] >= lo) & (xy[:, 0] <= hi) & (xy[:, 1] >= lo) & (xy[:, 1] <= hi)


def _fixed_count_sizes(c: float, b: float, d_lo: float, d_hi: float, n: int, rng: np.random.Generator):
    """n diameters from a power-law SFD restricted to [d_lo, d_hi]."""
    lo, hi = d_lo**-b, d_hi**-b
    return (lo - rng.random(n) * (lo - hi)) ** (-1.0 / b)


AVOID_D = 2.5  # m: craters at least this wide are kept off the rover's path


def _place_craters(p: dict, extent: float, taper: float, path: dict, rng: np.random.Generator):
    """Diameters and centres: Trask equilibrium over the tile + large craters ahead + craters in view."""
    cp = p["craters"]
    lo, hi = taper, extent - taper
    area = (hi - lo) ** 2
    d_min, d_max = cp["diameter_m"]
    d = craters.sample_power_law(craters.TRASK_C * float(cp["trask_scale"]), 2.0, d_min, d_max, area, rng)
    xy = rng.uniform(lo, hi, (len(d), 2))
    # The rover (like a LESS driver) keeps out of craters it could not drive through.
    keep = (d < AVOID_D) | (_path_distance(path, xy) >= 0.5 * d + 0.5)
    # Whole rim inside the faded-edge band, so labels never mark a crater the edge taper flattened.
    keep &= (xy.min(1) >= lo + 0.5 * d) & (xy.max(1) <= hi - 0.5 * d)
    d, xy = d[keep], xy[keep]
    parts_d, parts_xy, parts_fresh = [d], [xy], [np.zeros(len(d), bool)]
    n_large = draw_int(cp["large_count"], rng)
    for _ in range(n_large):
        dl = draw(cp["large_diameter_m"], rng)
        fresh = rng.random() < float(cp.get("large_fresh_fraction", 0.0))
        for _try in range(20):  # in view, but the rover does not drive into it
            cand = _view_points(path, 1, rng, (0.5 * dl + 3.0, 0.5 * dl + 20.0))
            if _path_distance(path, cand)[0] >= 0.5 * dl + 1.5 and _inside(cand, lo + dl / 2, hi - dl / 2)[0]:
                parts_d.append(np.array([dl]))
                parts_xy.append(cand)
                parts_fresh.append(np.array([fresh]))
                break
    n_view = draw_int(cp["view_count"], rng)
    if n_view:
        dv = _fixed_count_sizes(1.0, 2.0, *cp["view_diameter_m"], n_view, rng)
        pv = _view_points(path, n_view, rng)
        ok = (_path_distance(path, pv) >= 0.5 * dv + 0.3) & _inside(pv, lo, hi)
        parts_d.append(dv[ok])
        parts_xy.append(pv[ok])
        parts_fresh.append(np.zeros(int(ok.sum()), bool))
    return np.concatenate(parts_d), np.concatenate(parts_xy), np.concatenate(parts_fresh)


def _place_rocks(
    p: dict, extent: float, taper: float, path: dict, crater_tab: dict, rng: np.random.Generator
):
    """Diameters and centres: SFD over the tile + in view + clusters on fresh-crater ejecta."""
    rp = p["rocks"]
    lo, hi = taper + 0.5, extent - taper - 0.5
    area = (hi - lo) ** 2
    d_min, d_max = rp["diameter_m"]
    d = rocks.sample_sizes(rp, d_min, d_max, area, rng)
    xy = rng.uniform(lo, hi, (len(d), 2))
    parts_d, parts_xy = [d], [xy]
    n_view = draw_int(rp["view_count"], rng)
    if n_view:
        dv = _fixed_count_sizes(1.0, float(rp.get("view_slope", 2.5)), *rp["view_diameter_m"], n_view, rng)
        parts_d.append(dv)
        parts_xy.append(_view_points(path, n_view, rng))
    n_clusters = int(rp.get("ejecta_clusters", 0))
    if n_clusters and len(crater_tab["diameter"]):
        fresh = np.flatnonzero(crater_tab["fresh"] & (crater_tab["diameter"] >= 1.5))
        fresh = fresh[np.argsort(-crater_tab["diameter"][fresh], kind="stable")][:n_clusters]
        for i in fresh:
            rad = 0.5 * crater_tab["diameter"][i]
            n = rng.poisson(float(rp["ejecta_rocks_per_m2"]) * 3.0 * np.pi * rad * rad)
            dc = _fixed_count_sizes(1.0, 2.5, 0.08, min(float(d_max), 0.15 * 2 * rad), n, rng)
            parts_d.append(dc)
            parts_xy.append(rocks.cluster_positions(crater_tab["x"][i], crater_tab["y"][i], rad, n, rng))
    d = np.concatenate(parts_d)
    xy = np.concatenate(parts_xy)
    keep = _inside(xy, lo, hi)
    return d[keep], xy[keep]


HALF_RES_D = (
    2.0  # craters at least this wide are stamped on a half-resolution grid (smooth at 5 cm; 4x cheaper)
)


def _stamp_craters(ctab: dict, n: int, texel: float, ejecta_albedo: float):
    """Crater height layer, negative margin, ids and albedo gain on the fine grid.

    Big (old, smooth) craters go on a half-resolution grid first and are upsampled; small ones are stamped on
    the full grid over them, which keeps the youngest-crater-wins id rule (small craters are younger).
    """
    big = np.flatnonzero(ctab["diameter"] >= HALF_RES_D)
    small = np.flatnonzero(ctab["diameter"] < HALF_RES_D)
    m = max(n // 2, 1)
    layer_h = np.zeros((m, m), np.float32)
    neg_h = np.full((m, m), -0.05, np.float32)
    id_h = np.zeros((m, m), np.int32)
    gain_h = np.ones((m, m), np.float32)
    if big.size:
        craters.stamp(layer_h, texel * n / m, (0.0, 0.0), ctab, id_h, neg_h, gain_h, ejecta_albedo, rows=big)
    size = (n, n)
    layer = cv2.resize(layer_h, size, interpolation=cv2.INTER_LINEAR)
    neg = cv2.resize(neg_h, size, interpolation=cv2.INTER_LINEAR)
    ids = cv2.resize(id_h, size, interpolation=cv2.INTER_NEAREST)
    gain = cv2.resize(gain_h, size, interpolation=cv2.INTER_LINEAR)
    if small.size:
        craters.stamp(layer, texel, (0.0, 0.0), ctab, ids, neg, gain, ejecta_albedo, rows=small)
    return layer, neg, ids, gain


def build(params: dict, seed: int, index: int, frames: int) -> tuple[Terrain, dict, dict]:
    """Terrain (baked for its sun), the rover path, and the drawn parameters (for metadata)."""
    tp = params["terrain"]
    clearance = labels.clearance(params)
    rng_p = rng_for(seed, index, "params")
    n, texel = int(tp["size"]), float(tp["texel_m"])
    extent = n * texel
    taper = float(tp["edge_taper_m"])
    hurst = draw(tp["hurst"], rng_p)
    nu = draw(tp["nu_1m"], rng_p)
    path = plan_path(params["trajectory"], extent, frames, rng_for(seed, index, "path"))
    coarse, height = relief(
        n, texel, int(tp["coarse_size"]), float(tp["coarse_texel_m"]), hurst, nu,
        float(tp["crossover_m"]), taper, rng_for(seed, index, "coarse"), rng_for(seed, index, "fine"),
    )  # fmt: skip
    rng_a = rng_for(seed, index, "albedo")
    base_albedo = draw(tp["albedo"], rng_p)
    albedo = albedo_map(n, base_albedo, float(tp["albedo_noise"]), rng_a)
    coarse.albedo = albedo_map(coarse.size, base_albedo, float(tp["albedo_noise"]), rng_a)
    # Craters go into their own layer, faded at the tile edge like the fine fBm (no seam with the far field).
    rng_c = rng_for(seed, index, "craters")
    cd, cxy, cfresh = _place_craters(params, extent, taper, path, rng_c)
    ctab = craters.crater_table(cd, cxy, params["craters"], rng_c, clearance, force_fresh=cfresh)
    crater_layer, neg, crater_id, gain = _stamp_craters(
        ctab, n, texel, float(params["craters"]["ejecta_albedo"])
    )
    height += crater_layer * edge_taper(n, taper / texel)
    albedo *= gain
    del crater_layer
    # Rocks, seated on the cratered ground.
    rng_r = rng_for(seed, index, "rocks")
    rd, rxy = _place_rocks(params, extent, taper, path, ctab, rng_r)
    small = rd < min(0.12, 1.5 * clearance)
    order = np.argsort(-rd[~small], kind="stable")
    big_d, big_xy = rd[~small][order], rxy[~small][order]
    rtab = rocks.rock_table(big_d, big_xy, params["rocks"], rng_r)
    too_tall = (rtab["shape_height"] * (1 - rtab["burial"]) > 0.5) & (
        _path_distance(path, big_xy) < float(params["rocks"]["corridor_m"]) + 0.5 * big_d
    )
    rtab = {k: v[~too_tall] for k, v in rtab.items()}
    other = height.copy()
    elig = np.full((n, n), -1e3, np.float32)
    rock_id = np.zeros((n, n), np.int32)
    gain = np.ones((n, n), np.float32)
    rocks.stamp_small(
        height, texel, (0.0, 0.0), rd[small], rxy[small], rng_for(seed, index, "small_rocks"), other, gain
    )
    res = rocks.stamp(height, texel, (0.0, 0.0), rtab, clearance, elig, other, rock_id, gain)
    rtab.update(res)
    final = np.maximum(elig, other)
    pos = np.clip(elig - other, -0.02, 0.02).astype(np.float32)
    albedo *= gain
    fine = Tile(height=final, texel=texel, origin=(0.0, 0.0), albedo=albedo)
    terrain = Terrain(
        fine=fine,
        coarse=coarse,
        labels=cv2.merge([pos, neg]),
        rock_id=rock_id,
        crater_id=crater_id,
        rocks=rtab,
        craters=ctab,
        detail=detail_texture(512, rng_for(seed, index, "detail")),
        detail_texel=float(tp["detail_m"]),
    )
    sun = _choose_sun(terrain, params, path, rng_for(seed, index, "sun"))
    info = {
        "hurst": round(hurst, 4),
        "nu_1m_m": round(nu, 5),
        "albedo": round(base_albedo, 4),
        "craters": len(ctab["diameter"]),
        "hazardous_craters": int(ctab["hazard"].sum()),
        "rocks": len(rtab["diameter"]),
        "positive_rocks": int(rtab["positive"].sum()),
        "small_rocks": int(small.sum()),
        **sun,
    }
    return terrain, path, info


def _choose_sun(terrain: Terrain, params: dict, path: dict, rng: np.random.Generator) -> dict:
    """Sun elevation/azimuth from the family's bands; re-drawn (higher) while too little of the view is lit."""
    sp = params["sun"]
    band = sp["elevation_deg"]
    e_hi = float(band[1]) if isinstance(band, list | tuple) else float(band)
    pen = bool(params["photometry"].get("penumbra", True))
    probe = _view_points(path, 2000, np.random.default_rng(12345))
    tries = 0
    el = draw(sp["elevation_deg"], rng)
    while True:
        az = _sun_azimuth(path, sp, rng)
        terrain.bake(float(az), float(np.radians(el)), penumbra=pen)
        lit = _lit_at(terrain, probe)
        if lit >= float(sp["min_lit_fraction"]) or tries >= 8:
            break
        tries += 1
        el = float(rng.uniform(el, max(el, e_hi)))
    az_deg = float(np.degrees(az)) % 360.0
    return {"sun_elevation_deg": round(el, 4), "sun_azimuth_deg": round(az_deg, 4), "sun_redraws": tries,
            "view_lit_fraction": round(lit, 4)}  # fmt: skip


SUN_CLEAR_DEG = (
    50.0  # the sun stays this far (in azimuth) from the optical axis in every frame: never in view
)


def _sun_azimuth(path: dict, sp: dict, rng: np.random.Generator) -> float:
    """Sun azimuth relative to the initial heading, re-drawn while the turning rover would look into it."""
    best, best_gap = 0.0, -1.0
    for _ in range(32):
        az = float(path["yaw"][0] + np.radians(draw(sp["azimuth_from_heading_deg"], rng)))
        rel = np.angle(np.exp(1j * (az - path["yaw"])))
        gap = float(np.degrees(np.abs(rel).min()))
        if gap >= SUN_CLEAR_DEG:
            return az
        if gap > best_gap:
            best, best_gap = az, gap
    return best


def _lit_at(terrain: Terrain, xy: np.ndarray) -> float:
    tile = terrain.fine
    mx, my = tile.pixel(xy[:, 0], xy[:, 1])
    ok = (mx >= 0) & (my >= 0) & (mx < tile.size - 1) & (my < tile.size - 1)
    if not ok.any():
        return 1.0
    ix, iy = mx[ok].astype(np.int64), my[ok].astype(np.int64)
    return float(tile.layers[iy, ix, 3].mean())


def planted_terrain(
    size: int,
    texel: float,
    clearance: float,
    rocks: list[dict] | tuple = (),
    craters_: list[dict] | tuple = (),
    height: np.ndarray | None = None,
    albedo: float = 0.12,
) -> Terrain:
    """A hand-made terrain: flat (or `height`) ground with the given craters and rocks, labels baked by the
    same rules as generated terrains (tests, examples). Not baked for a sun: call `terrain.bake(az, el)`.

    rocks: dicts with x, y, diameter, height (shape height above its base), and optional burial (fraction of
    the height), axis_ratio, angle; plain domes, so the exposed height on flat ground is height x (1 - burial).
    craters_: dicts with x, y, diameter, depth (rim-to-floor, metres) and optional sigma_over_d (degradation).
    """
    n = int(size)
    ground = np.zeros((n, n), np.float32) if height is None else np.asarray(height, np.float32).copy()
    neg = np.full((n, n), -0.05, np.float32)
    crater_id = np.zeros((n, n), np.int32)
    ctab = craters.planted_table(list(craters_), clearance)
    if len(ctab["diameter"]):
        craters.stamp(ground, texel, (0.0, 0.0), ctab, crater_id, neg)
    rtab = {
        "x": np.array([r["x"] for r in rocks], np.float64),
        "y": np.array([r["y"] for r in rocks], np.float64),
        "diameter": np.array([r["diameter"] for r in rocks], np.float64),
        "axis_ratio": np.array([r.get("axis_ratio", 1.0) for r in rocks], np.float64),
        "angle": np.array([r.get("angle", 0.0) for r in rocks], np.float64),
        "shape_height": np.array([r["height"] for r in rocks], np.float64),
        "power": np.full(len(rocks), 0.4),
        "burial": np.array([r.get("burial", 0.0) for r in rocks], np.float64),
        "harmonics": np.zeros((len(rocks), 3, 2)),
        "facet_seed": np.zeros(len(rocks), np.int64),
        "facets": np.zeros(len(rocks), bool),
        "albedo_factor": np.full(len(rocks), 1.5),
    }
    other = ground.copy()
    elig = np.full((n, n), -1e3, np.float32)
    rock_id = np.zeros((n, n), np.int32)
    gain = np.ones((n, n), np.float32)
    rtab.update(rocks_mod.stamp(ground, texel, (0.0, 0.0), rtab, clearance, elig, other, rock_id, gain))
    pos = np.clip(elig - other, -0.02, 0.02).astype(np.float32)
    fine = Tile(height=np.maximum(elig, other), texel=texel, origin=(0.0, 0.0),
                albedo=(np.full((n, n), albedo, np.float32) * gain))  # fmt: skip
    return Terrain(
        fine=fine,
        labels=cv2.merge([pos, neg]),
        rock_id=rock_id,
        crater_id=crater_id,
        rocks=rtab,
        craters=ctab,
    )
