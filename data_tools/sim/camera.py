"""The LESS-compatible pinhole camera and rover-body poses.

Default: 640x480, 90 deg horizontal FOV (fx = fy = 320, cx = 320, cy = 240), camera centre 1.5 m above and 1 m
ahead of the rover origin, rigid to the body (pitch = roll = 0 relative to it). World frame: x, y horizontal,
z up. Camera frame: OpenCV (x right, y down, z forward); pixel (u, v) has its centre at (u + 0.5, v + 0.5).
Body frame: x forward, y left, z up; R_body = Rz(yaw) Ry(-pitch) Rx(roll), pitch > 0 = nose up.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

# Columns: the camera axes (x right, y down, z forward) expressed in the body frame (x fwd, y left, z up).
CAM_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int = 640, height: int = 480, hfov_deg: float = 90.0) -> Intrinsics:
        """Square pixels, principal point at the image centre (LESS/AirSim convention)."""
        f = round(0.5 * width / np.tan(np.radians(hfov_deg) / 2.0), 9)  # 90 deg -> exactly 320 at 640 px
        return cls(width, height, float(f), float(f), width / 2.0, height / 2.0)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def body_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Body -> world rotation; pitch > 0 raises the nose, roll > 0 lowers the right side."""
    return rot_z(yaw) @ rot_y(-pitch) @ rot_x(roll)


@dataclass(frozen=True)
class Pose:
    """Camera pose: centre in world coordinates and body angles (radians)."""

    position: tuple[float, float, float]
    yaw: float
    pitch: float = 0.0
    roll: float = 0.0

    @property
    def centre(self) -> np.ndarray:
        return np.asarray(self.position, np.float64)

    def rotation(self) -> np.ndarray:
        """Camera -> world rotation (columns: camera x, y, z axes in world coordinates)."""
        return body_rotation(self.yaw, self.pitch, self.roll) @ CAM_IN_BODY

    @property
    def level(self) -> bool:
        return abs(self.pitch) < 1e-9 and abs(self.roll) < 1e-9

    def as_dict(self) -> dict:
        return {
            "position_m": [round(float(v), 6) for v in self.position],
            "yaw_deg": round(float(np.degrees(self.yaw)), 6),
            "pitch_deg": round(float(np.degrees(self.pitch)), 6),
            "roll_deg": round(float(np.degrees(self.roll)), 6),
            "rotation_cam_to_world": np.round(self.rotation(), 9).tolist(),
        }


def camera_pose(
    origin: np.ndarray, yaw: float, pitch: float, roll: float, height_m: float, forward_m: float
) -> Pose:
    """Camera rigid to the rover body: mounted `forward_m` ahead and `height_m` above the body origin."""
    r = body_rotation(yaw, pitch, roll)
    centre = np.asarray(origin, np.float64) + r @ np.array([forward_m, 0.0, height_m])
    return Pose(tuple(float(c) for c in centre), float(yaw), float(pitch), float(roll))


@functools.lru_cache(maxsize=8)
def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) float32 camera-frame rays with z = 1 through each pixel centre (read-only, cached)."""
    u = (np.arange(intr.width) + 0.5 - intr.cx) / intr.fx
    v = (np.arange(intr.height) + 0.5 - intr.cy) / intr.fy
    rays = np.empty((intr.height, intr.width, 3), np.float32)
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    rays.setflags(write=False)
    return rays


@functools.lru_cache(maxsize=8)
def pixel_units(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Flattened unit camera rays (H*W, 3) and 1 / |ray| for the z = 1 rays (H*W,), float32, cached."""
    rays = pixel_rays(intr).reshape(-1, 3)
    inv = (1.0 / np.sqrt((rays.astype(np.float64) ** 2).sum(1))).astype(np.float32)
    unit = np.ascontiguousarray(rays * inv[:, None], dtype=np.float32)
    unit.setflags(write=False)
    inv.setflags(write=False)
    return unit, inv
