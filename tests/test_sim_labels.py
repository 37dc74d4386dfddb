"""Label rules on planted objects (data_tools/sim/labels.py, craters.py, rocks.py)."""

import numpy as np
import pytest

from data_tools.sim import craters, labels, scenes
from data_tools.sim.camera import Intrinsics, Pose
from data_tools.sim.landscape import planted_terrain
from data_tools.sim.render import render

RENDER = scenes.load_presets()["defaults"]["render"]
INTR = Intrinsics.from_fov(320, 240, 90.0)
POSE = Pose((1.0, 6.4, 1.5), 0.0)  # looking +x along y = 6.4 m
CLEAR = 0.10
N, TEXEL = 768, 0.025


def rendered(terrain):
    terrain.bake(np.radians(200.0), np.radians(25.0))
    geom = render(terrain, INTR, POSE, RENDER)
    label, rock, crater = labels.label_frame(geom, terrain)
    return geom, label, rock, crater


def world_points(depth: np.ndarray) -> np.ndarray:
    """Back-project the planar depth map with K and the pose (what a dataset user would do)."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    cam = np.stack([(u + 0.5 - INTR.cx) / INTR.fx * z, (v + 0.5 - INTR.cy) / INTR.fy * z, z], 1)
    return v, u, cam @ POSE.rotation().T + POSE.centre


@pytest.mark.parametrize(("exposed", "positive"), [(CLEAR + 0.01, True), (CLEAR - 0.01, False)])
def test_rock_just_above_or_below_clearance(exposed, positive):
    burial = 0.2
    rock = {"x": 4.0, "y": 6.4, "diameter": 0.5, "height": exposed / (1 - burial), "burial": burial}
    t = planted_terrain(N, TEXEL, CLEAR, rocks=[rock])
    assert t.rocks["exposed_height"][0] == pytest.approx(exposed, abs=2e-3)
    _, label, rock_px, _ = rendered(t)
    seen = (rock_px == 1).sum()
    assert seen > 100  # the rock is in view either way
    n_pos = (label == labels.POSITIVE).sum()
    if positive:
        assert n_pos > 0.8 * seen
    else:
        assert n_pos == 0
    assert (label == labels.NEGATIVE).sum() == 0


@pytest.mark.parametrize(("depth", "negative"), [(CLEAR + 0.02, True), (CLEAR - 0.02, False)])
@pytest.mark.parametrize("sigma", [0.0, 0.15])
def test_crater_deeper_or_shallower_than_clearance(depth, negative, sigma):
    crater = {"x": 7.0, "y": 6.4, "diameter": 2.0, "depth": depth, "sigma_over_d": sigma}
    t = planted_terrain(N, TEXEL, CLEAR, craters_=[crater])
    # the stamped terrain really has that rim-to-floor depth
    i, j = int(6.4 / TEXEL), int(7.0 / TEXEL)
    relief = t.fine.height[i, j - 60 : j + 60]
    assert relief.max() - relief.min() == pytest.approx(depth, rel=0.05)
    _, label, _, crater_px = rendered(t)
    n_neg = (label == labels.NEGATIVE).sum()
    if negative:
        assert n_neg > 0.5 * (crater_px == 1).sum() > 100
    else:
        assert n_neg == 0
    assert (label == labels.POSITIVE).sum() == 0


def test_label_pixels_lie_on_the_planted_objects():
    rock = {"x": 5.0, "y": 5.9, "diameter": 0.6, "height": 0.3, "burial": 0.1}
    crater = {"x": 8.0, "y": 7.2, "diameter": 2.4, "depth": 0.25}
    t = planted_terrain(N, TEXEL, CLEAR, rocks=[rock], craters_=[crater])
    geom, label, _, _ = rendered(t)
    v, u, p = world_points(geom.depth)
    cls = label[v, u]
    pos, neg = cls == labels.POSITIVE, cls == labels.NEGATIVE
    assert pos.sum() > 200 and neg.sum() > 200
    # positive pixels: on the rock (inside its footprint, above the ground)
    r_rock = np.hypot(p[pos, 0] - rock["x"], p[pos, 1] - rock["y"])
    assert r_rock.max() <= 0.5 * rock["diameter"] + 2 * TEXEL
    assert p[pos, 2].min() > -0.01
    # negative pixels: inside the rim crest of the crater (r/R <= 1), below the rim
    r_cr = np.hypot(p[neg, 0] - crater["x"], p[neg, 1] - crater["y"])
    assert r_cr.max() <= 0.5 * crater["diameter"] + 2 * TEXEL
    # and background pixels are not on either object
    bg = cls == labels.BACKGROUND
    inside_rock = np.hypot(p[bg, 0] - rock["x"], p[bg, 1] - rock["y"]) < 0.5 * rock["diameter"] * 0.8
    inside_crater = np.hypot(p[bg, 0] - crater["x"], p[bg, 1] - crater["y"]) < 0.5 * crater["diameter"] * 0.9
    assert inside_rock.sum() == 0 and inside_crater.sum() == 0


def test_rock_inside_crater_is_positive_and_shadows_keep_labels():
    crater = {"x": 7.0, "y": 6.4, "diameter": 3.0, "depth": 0.4}
    rock = {"x": 7.0, "y": 6.4, "diameter": 0.5, "height": 0.3}
    t = planted_terrain(N, TEXEL, CLEAR, rocks=[rock], craters_=[crater])
    t.bake(np.radians(180.0), np.radians(5.0))  # low sun from behind the crater: its interior is shadowed
    geom = render(t, INTR, POSE, RENDER)
    label, rock_px, _ = labels.label_frame(geom, t)
    on_rock = rock_px == 1
    assert (label.reshape(-1)[geom.index][on_rock] == labels.POSITIVE).mean() > 0.8
    from data_tools.sim import photometry

    sh = photometry.shade(geom, t, INTR.fx, scenes.load_presets()["defaults"]["photometry"])
    cls = label.reshape(-1)[geom.index]
    assert ((sh.lit < 0.05) & (cls == labels.NEGATIVE)).sum() > 100  # shadowed crater interior stays negative


def test_profile_lut_matches_the_diffusion_table():
    """Rim-to-floor depth / D of the blurred Fassett & Thomson profile."""
    lut = craters.profile_lut()
    table = {0.0: 0.217, 0.04: 0.207, 0.08: 0.187, 0.1: 0.174, 0.15: 0.137, 0.2: 0.102, 0.3: 0.054}
    for s, want in table.items():
        got = lut["depth"][craters.level_of(s)]
        assert got == pytest.approx(want, abs=0.006), s
    assert craters.ft_profile(np.array([0.0, 0.98, 1.5]))[[0, 1, 2]] == pytest.approx(
        [-0.181, 0.0368, 0.0], abs=1e-3
    )


def test_clearance_travels_in_the_parameters():
    """The clearance is read from the family's parameters by labels.py, nowhere else."""
    from data_tools.sim import landscape

    params = scenes.family_params(scenes.load_presets(), "LR")
    params["terrain"].update(size=384, coarse_size=256)
    tables = {}
    for clearance in (0.05, 0.40):
        params["labels"]["clearance_m"] = clearance
        assert labels.clearance(params) == clearance
        assert labels.rule_record(params, np.array([5, 3, 2]))["clearance_m"] == clearance
        terrain, _, _ = landscape.build(params, 0, 0, 3)
        tables[clearance] = terrain
    for clearance, t in tables.items():
        np.testing.assert_array_equal(t.craters["hazard"], t.craters["depth"] >= clearance)
        np.testing.assert_array_equal(t.rocks["positive"], t.rocks["exposed_height"] >= clearance)
    assert tables[0.05].craters["hazard"].sum() > tables[0.40].craters["hazard"].sum()
