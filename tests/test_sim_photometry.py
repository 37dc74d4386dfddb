"""Photometry and the camera chain (data_tools/sim/photometry.py)."""

from itertools import pairwise

import numpy as np
import pytest

from data_tools.sim import photometry, scenes
from data_tools.sim.camera import Intrinsics, Pose
from data_tools.sim.render import render
from data_tools.sim.terrain import Terrain, flat_tile

DEFAULTS = scenes.load_presets()["defaults"]
INTR = Intrinsics.from_fov(160, 120, 90.0)
POSE = Pose((2.0, 8.0, 1.5), 0.0)


def frame(terrain: Terrain, az: float, el: float, sensor: dict | None = None, seed: int = 0):
    terrain.bake(az, el)
    geom = render(terrain, INTR, POSE, DEFAULTS["render"])
    sh = photometry.shade(geom, terrain, INTR.fx, DEFAULTS["photometry"])
    cfg = {**DEFAULTS["sensor"], **(sensor or {})}
    pattern = photometry.SensorPattern.draw(INTR, cfg, np.random.default_rng(1))
    rgb, _ = photometry.image(geom, sh, INTR, cfg, pattern, np.random.default_rng(seed))
    return geom, sh, rgb


def test_lunar_lambert_reference_values():
    assert photometry.lunar_lambert(np.float32(1), np.float32(1), np.float32(0)) == pytest.approx(1.0)
    assert photometry.lunar_lambert_l(np.array([0.0, 30.0, 60.0, 90.0, 150.0])) == pytest.approx(
        [1.0, 0.60838, 0.41584, 0.18586, 0.0], abs=1e-4
    )
    assert photometry.lunar_lambert(np.float32(-0.2), np.float32(0.5), np.float32(40.0)) == 0.0


def test_brightness_falls_as_the_sun_gets_lower():
    t = Terrain(fine=flat_tile(512, 0.025))
    az = np.radians(150.0)  # from behind-left, out of the view
    rad, dn = [], []
    for el in (60.0, 30.0, 10.0, 3.0):
        _, sh, rgb = frame(t, az, np.radians(el), {"exposure": "fixed"})
        rad.append(float(sh.radiance.mean()))
        dn.append(float(rgb[INTR.height // 2 + 2 :].mean()))
    assert all(a > b for a, b in pairwise(rad))
    assert all(a > b for a, b in pairwise(dn))
    # with the default (bounded) auto-exposure a low sun still gives a darker image
    _, _, hi = frame(t, az, np.radians(50.0))
    _, _, lo = frame(t, az, np.radians(3.0))
    assert lo[INTR.height // 2 :].mean() < hi[INTR.height // 2 :].mean()


def test_shadowed_ground_is_darker_than_lit_ground_at_the_same_distance():
    n = 768  # 19.2 m tile; camera at (2, 8) looking +x, so +y is to its left
    h = np.zeros((n, n), np.float32)
    h[400:404, 160:720] = 0.5  # a 0.5 m wall along x at y = 10 m, 2 m left of the camera
    t = Terrain(fine=flat_tile(n, 0.025))
    t.fine.height = h
    # Sun from the left (toward +y) at 10 deg: the wall's shadow covers y from 10 m down to ~7.2 m.
    geom, sh, rgb = frame(t, np.radians(90.0), np.radians(10.0))
    lit = sh.lit
    assert (lit < 0.05).any() and (lit > 0.95).any()
    # same image row = same distance on flat ground: compare shadowed and sunlit ground pixels of each row
    rows, cols = np.unravel_index(geom.index, geom.shape)
    ground = np.abs(geom.points[:, 2]) < 1e-3
    grey = rgb.mean(2)
    checked = 0
    for r in np.unique(rows):
        sel = (rows == r) & ground
        dark, bright = sel & (lit < 0.05), sel & (lit > 0.95)
        if dark.sum() >= 3 and bright.sum() >= 3:
            assert grey[r, cols[dark]].mean() < 0.3 * grey[r, cols[bright]].mean()
            checked += 1
    assert checked >= 10


def test_sky_is_black():
    t = Terrain(fine=flat_tile(512, 0.025))
    geom, _, rgb = frame(t, np.radians(120.0), np.radians(30.0))
    sky = geom.depth == 0
    assert sky[: INTR.height // 2 - 3].all()
    assert rgb[: INTR.height // 2 - 3].mean() < 3.0  # read noise only
    assert np.percentile(rgb[: INTR.height // 2 - 3], 99.9) < 12
    assert rgb[INTR.height // 2 + 5 :].mean() > 40  # the lit ground is not


def test_hapke_table_is_physical_and_normalised():
    p = tuple(sorted((k, float(v)) for k, v in DEFAULTS["photometry"]["hapke"].items()))
    table = photometry.HapkeTable.build(p)
    assert np.isfinite(table.table).all() and (table.table >= 0).all()
    mu = np.full(5, 0.8, np.float32)
    cg = np.full(5, 0.5, np.float32)
    vals = table(np.linspace(0.1, 1.0, 5).astype(np.float32), mu, cg)
    assert np.all(np.diff(vals) > 0)  # brighter with higher sun on the facet
    ref = table(np.array([np.cos(np.radians(30))], np.float32), np.ones(1, np.float32),
                np.array([np.cos(np.radians(30))], np.float32))  # fmt: skip
    ll = photometry.lunar_lambert(np.float32(np.cos(np.radians(30))), np.float32(1.0), np.float32(30.0))
    assert ref[0] == pytest.approx(float(ll), rel=0.05)


def test_noise_is_unit_and_deterministic():
    a = photometry.unit_noise(np.random.default_rng(3), (200, 300))
    b = photometry.unit_noise(np.random.default_rng(3), (200, 300))
    assert np.array_equal(a, b)
    assert abs(a.mean()) < 0.02 and abs(a.std() - 1.0) < 0.02
