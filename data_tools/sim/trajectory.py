"""Rover trajectories over a terrain and the camera poses along them.

The rover drives into the fine tile from near one edge at a constant speed with a slowly turning heading and
captures at `capture_hz` (LESS: 10 Hz). On rough ground the body (hence the rigid camera) pitches and rolls with
the local slope, measured between wheel-contact patches, plus a little suspension jitter, clamped to the family's
tilt limits. The path is planned before the terrain is built so objects can be placed in view of it.
"""

from __future__ import annotations

import numpy as np

from data_tools.sim.camera import Pose, camera_pose
from data_tools.sim.render import terrain_heights
from data_tools.sim.scenes import draw
from data_tools.sim.terrain import Terrain

WHEELBASE = 1.5  # m, front-back contact distance used for pitch
TRACK = 1.2  # m, left-right contact distance used for roll
PATCH = 0.25  # m, half-size of the patch averaged under each contact


def plan_path(cfg: dict, extent: float, frames: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Rover origin x, y and heading per frame (world frame of the fine tile)."""
    dt = 1.0 / float(cfg["capture_hz"])
    step = float(cfg["speed_mps"]) * dt
    heading0 = np.radians(draw(cfg["heading_deg"], rng))
    rate = np.radians(draw(cfg["yaw_rate_deg_s"], rng))
    wobble = rng.uniform(0.0, 2 * np.pi)
    t = np.arange(frames) * dt
    # Heading turns at `rate` with a slow sinusoidal wander (period ~20 s).
    yaw = heading0 + rate * t + 0.05 * np.sin(2 * np.pi * t / 20.0 + wobble)
    x = np.empty(frames)
    y = np.empty(frames)
    x[0] = float(cfg["start_x_m"])
    y[0] = extent / 2.0 + rng.uniform(-0.12, 0.12) * extent
    for k in range(1, frames):
        x[k] = x[k - 1] + step * np.cos(yaw[k - 1])
        y[k] = y[k - 1] + step * np.sin(yaw[k - 1])
    return {"x": x, "y": y, "yaw": yaw, "t": t}


def _patch_height(terrain: Terrain, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Mean ground height over a small patch around each point (wheels do not follow single texels)."""
    o = np.linspace(-PATCH, PATCH, 5)
    ox, oy = np.meshgrid(o, o)
    px = (x[:, None] + ox.ravel()[None]).astype(np.float32)
    py = (y[:, None] + oy.ravel()[None]).astype(np.float32)
    return terrain_heights(terrain, px, py).mean(1)


def rover_poses(
    terrain: Terrain, path: dict, camera: dict, cfg: dict, rng: np.random.Generator, level: bool = False
) -> list[Pose]:
    """Camera pose per frame: body origin on the ground, pitch/roll from the contact patches."""
    x, y, yaw = path["x"], path["y"], path["yaw"]
    f = np.stack([np.cos(yaw), np.sin(yaw)], 1)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    hb, wt = WHEELBASE / 2, TRACK / 2
    front = _patch_height(terrain, x + hb * f[:, 0], y + hb * f[:, 1])
    back = _patch_height(terrain, x - hb * f[:, 0], y - hb * f[:, 1])
    lft = _patch_height(terrain, x + wt * left[:, 0], y + wt * left[:, 1])
    rgt = _patch_height(terrain, x - wt * left[:, 0], y - wt * left[:, 1])
    z = 0.25 * (front + back + lft + rgt)
    pitch = np.arctan2(front - back, WHEELBASE)
    roll = np.arctan2(lft - rgt, TRACK)
    jit = np.radians(float(cfg["tilt_jitter_deg"]))
    pitch = pitch + jit * rng.standard_normal(len(x))
    roll = roll + jit * rng.standard_normal(len(x))
    pmax, rmax = np.radians(float(cfg["max_pitch_deg"])), np.radians(float(cfg["max_roll_deg"]))
    pitch = np.clip(pitch, -pmax, pmax)
    roll = np.clip(roll, -rmax, rmax)
    if level:
        pitch = np.zeros_like(pitch)
        roll = np.zeros_like(roll)
    h, fwd = float(camera["height_m"]), float(camera["forward_m"])
    return [
        camera_pose(np.array([x[k], y[k], z[k]]), float(yaw[k]), float(pitch[k]), float(roll[k]), h, fwd)
        for k in range(len(x))
    ]
