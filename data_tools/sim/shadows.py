"""Hard shadows from one distant sun on a heightfield: the rotated cumulative-maximum method.

The tile is rotated so sunlight travels along +x'; with q(x') = h(x') + x' tan(e) a texel is lit iff
q(x') >= max over x'' < x' of q(x''). Tracking *where* that running maximum was set gives the occluder's distance
d, hence the occluder's elevation angle seen from the texel; the visible part of the 0.53 deg sun disc above that
horizon (taken linear across the disc) gives a physically sized penumbra (0.0093 d) instead of a blur
of fixed width.
Computed once per terrain and sun, O(N²).
"""

from __future__ import annotations

import cv2
import numpy as np

SUN_RADIUS = np.radians(0.2666)  # angular radius of the sun disc


def _rotation(n: int, azimuth: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Affine maps canvas -> tile and tile -> canvas; the canvas x' axis points along the light's travel."""
    lx, ly = -np.cos(azimuth), -np.sin(azimuth)  # light travels away from the sun
    size = int(np.ceil(n * (abs(lx) + abs(ly)))) + 2
    ct = (n - 1) / 2.0
    cc = (size - 1) / 2.0
    rot = np.array([[lx, -ly], [ly, lx]])  # columns: x' axis, y' axis in tile coordinates
    to_tile = np.hstack([rot, (np.array([ct, ct]) - rot @ np.array([cc, cc]))[:, None]])
    to_canvas = np.hstack([rot.T, (np.array([cc, cc]) - rot.T @ np.array([ct, ct]))[:, None]])
    return to_tile, to_canvas, size


def lit_fraction(
    height: np.ndarray,
    texel: float,
    azimuth: float,
    elevation: float,
    penumbra: bool = True,
) -> np.ndarray:
    """Fraction of the sun disc visible from each texel, float32 in [0, 1].

    azimuth: direction *to* the sun in the x-y plane, radians from +x toward +y; elevation in radians.
    Terrain outside the tile is taken as the replicated border (it neither hides nor invents occluders).
    penumbra=False gives the hard 0/1 test at the sun's centre.
    """
    n = height.shape[0]
    to_tile, to_canvas, size = _rotation(n, azimuth)
    rot = cv2.warpAffine(
        height,
        to_tile,
        (size, size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    e_test = max(elevation - SUN_RADIUS, 1e-4) if penumbra else elevation
    tan_e = np.float32(np.tan(e_test))
    x = np.arange(size, dtype=np.float32) * np.float32(texel)
    q = rot
    q += x[None, :] * tan_e
    top = np.maximum.accumulate(q, axis=1)
    if not penumbra:
        frac = (q >= top).astype(np.float32)
    else:
        # Column where the running maximum was set = the occluder; its distance d sizes the penumbra.
        idx = np.arange(size, dtype=np.int32)
        src = np.where(q >= top, idx[None, :], 0)
        np.maximum.accumulate(src, axis=1, out=src)
        np.subtract(idx[None, :], src, out=src)
        np.maximum(src, 1, out=src)
        # The occluder stands (top - q) above the lower-limb ray, i.e. (top - q) cos²e / d radians; the visible
        # part of the disc falls from 1 to 0 as that grows from 0 to one disc diameter (linear in between).
        scale = np.float32(np.cos(e_test) ** 2 / (2.0 * SUN_RADIUS * texel))
        frac = top
        frac -= q
        frac *= scale
        frac /= src.astype(np.float32)
        np.subtract(np.float32(1.0), frac, out=frac)
        np.clip(frac, 0.0, 1.0, out=frac)  # before resampling, or deep shadow would bleed into lit texels
    back = cv2.warpAffine(
        frac,
        to_canvas,
        (n, n),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return np.clip(back, 0.0, 1.0).astype(np.float32)
