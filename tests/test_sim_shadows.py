"""Hard shadows by the rotated cumulative maximum (data_tools/sim/shadows.py)."""

import cv2
import numpy as np
import pytest

from data_tools.sim.shadows import lit_fraction
from data_tools.sim.terrain import remap_points

TEXEL = 0.025
N = 640
HALF = 10  # box half-width in texels (0.5 m box)


def box_tile(height: float) -> np.ndarray:
    h = np.zeros((N, N), np.float32)
    c = N // 2
    h[c - HALF : c + HALF, c - HALF : c + HALF] = height
    return h


def shadow_length(lit: np.ndarray, azimuth: float) -> float:
    """Distance from the box edge to where the ground is half lit again, along the light's direction."""
    light = -np.array([np.cos(azimuth), np.sin(azimuth)])
    centre = N / 2 - 0.5  # texel-coordinate centre of the box
    exit_t = HALF / np.max(np.abs(light))  # ray from the centre leaves the square here (texels)
    t = np.arange(exit_t + 0.5, N / 2 - 2, 0.1)
    xs, ys = centre + t * light[0], centre + t * light[1]
    vals = remap_points(lit, xs.astype(np.float32), ys.astype(np.float32), cv2.INTER_LINEAR)
    assert vals[0] < 0.5, "ground just behind the box must be in shadow"
    end = t[np.argmax(vals >= 0.5)]
    return (end - exit_t) * TEXEL


@pytest.mark.parametrize(
    ("height", "elev_deg", "az_deg"),
    [(0.3, 10.0, 0.0), (0.3, 20.0, 30.0), (0.5, 35.0, 200.0), (0.2, 6.0, 123.0)],
)
def test_box_shadow_length_is_height_over_tan_elevation(height, elev_deg, az_deg):
    az, el = np.radians(az_deg), np.radians(elev_deg)
    lit = lit_fraction(box_tile(height), TEXEL, az, el)
    expected = height / np.tan(el)
    assert abs(shadow_length(lit, az) - expected) <= 2 * TEXEL


def test_flat_ground_fully_lit_and_box_top_lit():
    lit = lit_fraction(box_tile(0.3), TEXEL, np.radians(45), np.radians(15))
    c = N // 2
    assert lit[c, c] == pytest.approx(1.0)  # the top of the occluder sees the sun
    assert lit[20:60, 20:60].min() == pytest.approx(1.0)  # far from the box: lit
    flat = lit_fraction(np.zeros((128, 128), np.float32), TEXEL, 1.0, np.radians(3))
    assert flat.min() == pytest.approx(1.0)


def test_penumbra_widens_with_occluder_distance():
    """The sun's 0.53 deg disc: partial-shadow band grows with the distance to the occluder's edge."""
    h = np.zeros((N, N), np.float32)
    h[:, 300:320] = 2.0  # a wall across the tile, sun toward +x: shadow falls to -x
    el = np.radians(20)
    lit = lit_fraction(h, TEXEL, 0.0, el)
    row = lit[N // 2, :300]
    partial = np.flatnonzero((row > 0.02) & (row < 0.98))
    width_m = (partial.max() - partial.min() + 1) * TEXEL
    # ground distance of the band: occluder distance x disc diameter / (sin e cos e), with d = 2 / tan(e)
    d = 2.0 / np.tan(el)
    expected = d * np.radians(0.533) / (np.sin(el) * np.cos(el))
    assert 0.5 * expected < width_m < 2.0 * expected
    hard = lit_fraction(h, TEXEL, 0.0, el, penumbra=False)
    assert set(np.unique(hard[N // 2, :300])) <= {0.0, 1.0}
