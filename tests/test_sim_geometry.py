"""Simulator geometry against the pinhole model (data_tools/sim/camera.py, render.py)."""

import numpy as np
import pytest

from data_tools.sim import scenes
from data_tools.sim.camera import Intrinsics, Pose, camera_pose
from data_tools.sim.render import range_samples, render
from data_tools.sim.terrain import Terrain, flat_tile

RENDER = scenes.load_presets()["defaults"]["render"]


def flat_terrain(size=512, texel=0.025):
    t = Terrain(fine=flat_tile(size, texel))
    t.bake(0.3, np.radians(30.0))
    return t


def test_less_camera_defaults():
    k = Intrinsics.from_fov(640, 480, 90.0)
    assert (k.fx, k.fy, k.cx, k.cy) == (320.0, 320.0, 320.0, 240.0)
    pose = camera_pose(np.zeros(3), 0.0, 0.0, 0.0, height_m=1.5, forward_m=1.0)
    assert np.allclose(pose.centre, [1.0, 0.0, 1.5])
    # optical axis = body forward, image down = world down when level
    rot = pose.rotation()
    assert np.allclose(rot[:, 2], [1, 0, 0]) and np.allclose(rot[:, 1], [0, 0, -1])


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_flat_ground_level_camera_matches_pinhole(yaw):
    intr = Intrinsics.from_fov(640, 480, 90.0)
    h = 1.5
    geom = render(flat_terrain(), intr, Pose((3.0, 6.4, h), yaw), RENDER, cam_height=h)
    d = geom.depth
    v = np.arange(intr.height) + 0.5  # pixel-centre row
    # horizon at row cy: rows above it see sky (depth 0), rows below it see ground
    assert np.all(d[: int(intr.cy)] == 0)
    assert np.all(d[int(intr.cy) :] > 0)
    expected = h * intr.fy / (v[int(intr.cy) :] - intr.cy)
    got = d[int(intr.cy) :]
    near = expected < 100.0
    rel = np.abs(got[near] - expected[near, None]) / expected[near, None]
    assert rel.max() < 1e-4  # planar depth equals h fy / (v - cy) in every column
    assert np.allclose(geom.points[:, 2], 0.0, atol=1e-3)


def test_tilted_camera_points_lie_on_ground_and_reproject():
    intr = Intrinsics.from_fov(320, 240, 90.0)
    pose = Pose((3.0, 6.4, 1.5), 0.2, np.radians(-6.0), np.radians(5.0))
    geom = render(flat_terrain(), intr, pose, RENDER, cam_height=1.5)
    near = geom.dist < 40
    assert near.sum() > 0.3 * intr.width * intr.height
    assert np.abs(geom.points[near, 2]).max() < 2e-3
    # depth is the optical-axis coordinate of the hit point, and the point reprojects onto its pixel
    cam = (geom.points - pose.centre) @ pose.rotation()
    assert np.allclose(cam[:, 2], geom.depth.reshape(-1)[geom.index], rtol=1e-4, atol=1e-4)
    u = intr.fx * cam[:, 0] / cam[:, 2] + intr.cx - 0.5
    v = intr.fy * cam[:, 1] / cam[:, 2] + intr.cy - 0.5
    iv, iu = np.unravel_index(geom.index, geom.shape)
    assert np.abs(u - iu).max() < 1e-2 and np.abs(v - iv).max() < 1e-2
    # a downward pitch lowers the horizon below the image centre on the left/right edges alike
    first_ground = (geom.depth > 0).argmax(0)
    assert first_ground.min() < intr.cy  # pitched down: ground reaches above the centre row


def test_range_steps_are_half_a_row_on_flat_ground():
    r, n_fine = range_samples(320.0, 1.5, 0.3, 45.0, 0.0125, 0.12, 0.012, 192.0, 5000.0)
    dr = np.diff(r[:n_fine])
    assert dr.min() >= 0.0125 - 1e-9 and dr.max() <= 0.12 + 1e-9
    mid = (r[: n_fine - 1] > 4.0) & (r[: n_fine - 1] < 10.0)
    assert np.allclose(dr[mid], 0.5 * r[: n_fine - 1][mid] ** 2 / (1.5 * 320.0), rtol=1e-6)
    assert r[-1] >= 5000.0 and np.all(np.diff(r) > 0)


def test_far_field_closes_the_horizon():
    """A tile that ends short of the horizon must not become a false horizon: every row below cy hits."""
    intr = Intrinsics.from_fov(160, 120, 90.0)
    t = Terrain(fine=flat_tile(128, 0.025))  # 3.2 m tile, no far-field tile: the mean plane closes it
    geom = render(t, intr, Pose((1.0, 1.6, 1.5), 0.0), RENDER)
    assert np.all(geom.depth[int(intr.cy) :] > 0) and np.all(geom.depth[: int(intr.cy)] == 0)
