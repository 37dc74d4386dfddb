"""The column (VoxelSpace-style) renderer of a heightfield, exact for a level pinhole camera, plus the rotation
warp for a pitched/rolled camera.

Level camera: every image column is a vertical plane through the camera centre. Along it, at horizontal range r,
the terrain's slope from the camera is s = (h(r) - cz) / r; a pixel ray of slope t first meets the terrain at the
first range sample whose running maximum of s reaches t. All columns are processed at once: one bilinear
height lookup over (columns x samples), one cumulative maximum, one bincount that gives every pixel row its
first-hit sample, then linear refinement between the bracketing samples (exact on planar ground).
Tilted camera: render a virtual level camera with the same centre and yaw covering the real frustum, give each
real pixel the hit distance of its nearest virtual ray taken along the real ray, and refine it by one Newton
step onto the surface (depth and world points stay consistent: depth is recomputed from the warped world
points).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from data_tools.sim.camera import CAM_IN_BODY, Intrinsics, Pose, pixel_rays, pixel_units, rot_z
from data_tools.sim.terrain import Terrain, remap_points

SLOPE_CLIP = 100.0  # terrain slopes seen from the camera are clipped to ±100 (keeps the row search bounded)


@dataclass
class Geometry:
    """Per-pixel result of one render. Pixel arrays are flattened over the valid (non-sky) pixels `index`."""

    shape: tuple[int, int]
    index: np.ndarray  # int64 (n,) flat indices of pixels that hit terrain
    points: np.ndarray  # float32 (n, 3) world hit points
    view: np.ndarray  # float32 (n, 3) unit vectors from the point toward the camera
    dist: np.ndarray  # float32 (n,) distance camera -> point along the ray
    depth: np.ndarray  # float32 (H, W) planar depth (along the optical axis), 0 = sky
    in_fine: np.ndarray  # bool (n,) point lies on the fine tile

    @property
    def sky(self) -> np.ndarray:
        return self.depth <= 0


@functools.lru_cache(maxsize=16)
def range_samples(
    fy: float,
    cam_height: float,
    r_min: float,
    r_fine_max: float,
    dr_min: float,
    dr_max: float,
    far_growth: float,
    coarse_reach: float,
    far_range: float,
) -> tuple[np.ndarray, int]:
    """Ranges along each column: half a pixel row on flat ground, clamped to [dr_min, dr_max], up to r_fine_max;
    then geometric steps over the far-field tile; then one sample on the far mean plane. Returns (r, n_fine)."""
    out = [r_min]
    r = r_min
    k = 0.5 / (max(cam_height, 0.2) * fy)
    while r < r_fine_max:
        r += min(max(k * r * r, dr_min), dr_max)
        out.append(r)
    n_fine = len(out)
    while r < coarse_reach:
        r *= 1.0 + far_growth
        out.append(r)
    out.append(max(far_range, r * 2))
    arr = np.asarray(out, np.float64)
    arr.setflags(write=False)
    return arr, n_fine


def ranges_for(terrain: Terrain, intr: Intrinsics, cam_height: float, cfg: dict) -> tuple[np.ndarray, int]:
    coarse = terrain.coarse
    reach = 0.0 if coarse is None else 0.75 * coarse.extent
    return range_samples(
        float(intr.fy),
        round(float(cam_height), 1),
        float(cfg["r_min_m"]),
        float(cfg["r_fine_max_m"]),
        float(cfg["dr_min_m"]),
        float(cfg["dr_max_m"]),
        float(cfg["far_growth"]),
        float(reach),
        float(cfg["far_range_m"]),
    )


def terrain_heights(terrain: Terrain, x: np.ndarray, y: np.ndarray, fine: bool = True) -> np.ndarray:
    """Bilinear terrain height at world points: fine tile where it covers them, else the far field."""
    if fine:
        mx, my = terrain.fine.pixel(x, y)
        n = terrain.fine.size
        h = cv2.remap(terrain.fine.height, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out = (mx < 0) | (my < 0) | (mx > n - 1) | (my > n - 1)
    else:
        h = np.empty(x.shape, np.float32)
        out = np.ones(x.shape, bool)
    if out.any():
        if terrain.coarse is None:
            h[out] = terrain.far_height
        else:
            cx, cy = terrain.coarse.pixel(x[out], y[out])
            h[out] = remap_points(
                terrain.coarse.height, cx, cy, border=cv2.BORDER_CONSTANT, value=terrain.far_height
            )
    return h


def _ray_coords(tile, cx: float, cy: float, dx: np.ndarray, dy: np.ndarray, r: np.ndarray):
    """Texel coordinates of points c + r d for columns d (W, 1) and ranges r (1, S), or for matching 1-D d and
    r: two mult-adds."""
    inv = 1.0 / tile.texel
    ax = np.float32((cx - tile.origin[0]) * inv - 0.5)
    ay = np.float32((cy - tile.origin[1]) * inv - 0.5)
    return ax + (dx * np.float32(inv)) * r, ay + (dy * np.float32(inv)) * r


def _exit_range(tile, cx: float, cy: float, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Per column, the range at which the ray leaves the tile's texel-centre square (inf if never)."""
    lo = np.array([tile.origin[0], tile.origin[1]]) + 0.5 * tile.texel
    hi = lo + (tile.size - 1) * tile.texel
    out = np.full(dx.shape[0], np.inf)
    for c, d, a, b in (
        (cx, dx[:, 0].astype(np.float64), lo[0], hi[0]),
        (cy, dy[:, 0].astype(np.float64), lo[1], hi[1]),
    ):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d > 0, (b - c) / d, np.where(d < 0, (a - c) / d, np.inf))
        out = np.minimum(out, t)
    if not (lo[0] <= cx <= hi[0] and lo[1] <= cy <= hi[1]):
        out[:] = -np.inf  # camera off the fine tile: everything from the far field
    return out


def _column_heights(terrain: Terrain, centre: np.ndarray, dx, dy, rr: np.ndarray, n_fine: int) -> np.ndarray:
    """Heights (W, S) along every column: fine tile up to where each ray leaves it, far field beyond."""
    cx, cy = float(centre[0]), float(centre[1])
    nw, ns = dx.shape[0], rr.size
    h = np.empty((nw, ns), np.float32)
    rf = rr[None, :n_fine]
    mx, my = _ray_coords(terrain.fine, cx, cy, dx, dy, rf)
    h[:, :n_fine] = cv2.remap(terrain.fine.height, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out = rf > _exit_range(terrain.fine, cx, cy, dx, dy).astype(np.float32)[:, None]
    far = terrain.far_height
    if terrain.coarse is None:
        h[:, :n_fine][out] = far
        h[:, n_fine:] = far
        return h
    ctile = terrain.coarse
    if out.any():
        # Only where the ray has left the fine tile: the same two mult-adds, element by element.
        col, k = np.nonzero(out)
        cmx, cmy = _ray_coords(ctile, cx, cy, dx[col, 0], dy[col, 0], rf[0, k])
        h[:, :n_fine][out] = remap_points(ctile.height, cmx, cmy, border=cv2.BORDER_CONSTANT, value=far)
    if ns > n_fine:
        cmx, cmy = _ray_coords(ctile, cx, cy, dx, dy, rr[None, n_fine:])
        h[:, n_fine:] = cv2.remap(
            ctile.height, cmx, cmy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=far
        )
    return h


def column_render(
    terrain: Terrain,
    centre: np.ndarray,
    yaw: float,
    intr: Intrinsics,
    cols: tuple[int, int],
    rows: tuple[int, int],
    r: np.ndarray,
    n_fine: int,
) -> np.ndarray:
    """Hit distance (along the ray) for the level camera's pixels cols[0]..cols[1] x rows[0]..rows[1]
    (inclusive; may lie outside the image), float32 (rows, cols); 0 = sky.

    First-hit search without a binary search: in column c, pixel row v sees sample j iff smax_j >= t(v) with
    t(v) = (cy - v - 1/2) cos φ / fy linear in v, i.e. iff v >= w_j = cy - 1/2 - smax_j fy / cos φ. w_j does
    not increase with j, so the first hit of row v is the number of samples with ceil(w_j) > v: one bincount
    per frame and a suffix sum.
    """
    u = np.arange(cols[0], cols[1] + 1)
    nw, nh, ns = len(u), rows[1] - rows[0] + 1, len(r)
    phi = np.arctan((u + 0.5 - intr.cx) / intr.fx)
    cphi = np.cos(phi)
    dx = (cphi * np.cos(yaw) + np.sin(phi) * np.sin(yaw)).astype(np.float32)[:, None]
    dy = (cphi * np.sin(yaw) - np.sin(phi) * np.cos(yaw)).astype(np.float32)[:, None]
    rr = r.astype(np.float32)
    s = _column_heights(terrain, centre, dx, dy, rr, n_fine)
    s -= np.float32(centre[2])
    s *= (1.0 / rr)[None, :]
    np.clip(s, -SLOPE_CLIP, SLOPE_CLIP, out=s)
    smax = np.maximum.accumulate(s, axis=1)
    # Block-row coordinate of each sample; clipped to just outside the block *before* rounding, so float32
    # keeps a fine resolution where it matters (|w| < nh + 1).
    w = smax * (-intr.fy / cphi).astype(np.float32)[:, None]
    w += np.float32(intr.cy - 0.5 - rows[0])
    np.clip(w, -1.0, nh + 1.0, out=w)
    np.ceil(w, out=w)
    m = w.astype(np.int32)
    np.clip(m, 0, nh, out=m)
    top = int(m.min())  # rows above every column's horizon are sky: skip them below
    m += (np.arange(nw, dtype=np.int32) * (nh + 1))[:, None]
    hist = np.bincount(m.ravel(), minlength=nw * (nh + 1)).reshape(nw, nh + 1)
    # (nw, rows top..nh-1): number of samples with ceil(w) > row = index of the first hit
    j = np.cumsum(hist[:, :top:-1], axis=1)[:, ::-1]
    out = np.zeros((nh, nw), np.float32)
    if j.size == 0:
        return out
    sky = j >= ns
    first = j == 0
    np.clip(j, 1, ns - 1, out=j)
    flat = j + (np.arange(nw) * ns)[:, None]
    sf = s.reshape(-1)
    t = (intr.cy - 0.5 - rows[0] - np.arange(top, nh, dtype=np.float32))[None, :] * (cphi / intr.fy).astype(
        np.float32
    )[:, None]
    r0, r1 = rr[j - 1], rr[j]
    f0 = (sf[flat - 1] - t) * r0  # terrain minus ray height: < 0 before the hit, >= 0 at it
    f1 = (sf[flat] - t) * r1
    a = f0 / np.minimum(f0 - f1, -1e-12)
    np.clip(a, 0.0, 1.0, out=a)
    rh = r0 + a * (r1 - r0)
    rh[first] = rr[0]
    dist = rh * np.sqrt(1.0 + t * t)
    dist[sky] = 0.0
    out[top:] = dist.T
    return out


def rotate(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """m @ v for every 3-vector in v (..., 3), float32 (cv2.transform: numpy matmul is slow for K x 3 @ 3 x 3)."""
    flat = np.ascontiguousarray(v, np.float32).reshape(-1, 1, 3)
    return cv2.transform(flat, np.asarray(m, np.float32)).reshape(v.shape)


def _surface_at(terrain: Terrain, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height and gradient at world points: fine tile (looked up for all points at once, no masking), then the
    far field for the few points off the fine tile."""
    fine = terrain.fine
    mx, my = fine.pixel(x, y)
    h = remap_points(fine.height, mx, my)
    if fine.gradient is not None:
        g = remap_points(fine.gradient, mx, my)
        gx, gy = np.ascontiguousarray(g[:, 0]), np.ascontiguousarray(g[:, 1])
    else:
        gx = np.zeros(x.shape, np.float32)
        gy = np.zeros(x.shape, np.float32)
    n = fine.size
    out = np.flatnonzero((mx < 0) | (my < 0) | (mx > n - 1) | (my > n - 1))
    if out.size:
        h[out], gx[out], gy[out] = terrain.far_height, 0.0, 0.0
        tile = terrain.coarse
        if tile is not None:
            cx, cy = tile.pixel(x[out], y[out])
            h[out] = remap_points(tile.height, cx, cy, border=cv2.BORDER_CONSTANT, value=terrain.far_height)
            if tile.gradient is not None:
                g = remap_points(tile.gradient, cx, cy, border=cv2.BORDER_CONSTANT)
                gx[out], gy[out] = g[:, 0], g[:, 1]
    return h, gx, gy


def _newton_step(terrain: Terrain, points: np.ndarray, unit: np.ndarray, d: np.ndarray) -> np.ndarray:
    """One Newton step of f(d) = ray height - terrain height along each real ray, from the nearest virtual
    ray's hit: exact on planar ground, second order elsewhere; skipped where it would jump (silhouettes)."""
    h, gx, gy = _surface_at(terrain, points[:, 0], points[:, 1])
    f = points[:, 2] - h
    fp = unit[:, 2] - gx * unit[:, 0] - gy * unit[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        step = -f / fp
    # Half a pixel moves a grazing ray far along the ground, so steps up to a quarter of the distance are
    # genuine; bigger ones (ray nearly parallel to the surface) are not trusted and the distance is kept.
    ok = (fp < -1e-4) & (np.abs(step) < 0.25 * d)
    return np.where(ok, d + step, d).astype(np.float32)


def render(terrain: Terrain, intr: Intrinsics, pose: Pose, cfg: dict, cam_height: float = 1.5) -> Geometry:
    """Geometry of one frame: hit points, planar depth, view vectors."""
    rays = pixel_rays(intr)
    rot = pose.rotation()
    centre = pose.centre
    r, n_fine = ranges_for(terrain, intr, cam_height, cfg)
    if pose.level:
        dist = column_render(
            terrain, centre, pose.yaw, intr, (0, intr.width - 1), (0, intr.height - 1), r, n_fine
        )
    else:
        axis = rot[:, 2]
        yaw_v = float(np.arctan2(axis[1], axis[0]))
        rot_v = rot_z(yaw_v) @ CAM_IN_BODY
        m = (rot_v.T @ rot).astype(np.float32)  # real camera -> virtual level camera
        dv = rotate(rays, m)
        iz = 1.0 / dv[..., 2]
        up = intr.cx - 0.5 + intr.fx * dv[..., 0] * iz
        vp = intr.cy - 0.5 + intr.fy * dv[..., 1] * iz
        u0, u1 = int(np.floor(up.min())), int(np.ceil(up.max()))
        v0, v1 = int(np.floor(vp.min())), int(np.ceil(vp.max()))
        virt = column_render(terrain, centre, yaw_v, intr, (u0, u1), (v0, v1), r, n_fine)
        iu = np.rint(up).astype(np.int32) - u0
        iv = np.rint(vp).astype(np.int32) - v0
        dist = virt.reshape(-1)[iv * virt.shape[1] + iu]
    flat = dist.reshape(-1)
    index = np.flatnonzero(flat > 0)
    d = flat[index]
    units, inv_norms = pixel_units(intr)
    inv_norm = inv_norms[index]  # 1 / |ray| of the z = 1 camera ray: planar depth = distance x this
    unit = rotate(units[index], rot)
    points = unit * d[:, None]
    points += centre.astype(np.float32)
    if not pose.level:
        d = _newton_step(terrain, points, unit, d)
        points = unit * d[:, None]
        points += centre.astype(np.float32)
    depth = np.zeros(intr.height * intr.width, np.float32)
    depth[index] = d * inv_norm
    return Geometry(
        shape=(intr.height, intr.width),
        index=index,
        points=points,
        view=-unit,
        dist=d,
        depth=depth.reshape(intr.height, intr.width),
        in_fine=terrain.fine.inside(points[:, 0], points[:, 1]),
    )
