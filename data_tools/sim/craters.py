"""Craters: equilibrium size-frequency sampling, the fresh simple-crater profile, diffusion degradation, stamping
(the label rule is in data_tools/sim/labels.py).

Profile: Fassett & Thomson 2014 polynomial (h in units of D, r = distance / radius; rim +0.0368 D at r = 0.98,
floor -0.181 D, zero at r = 1.5), vertically rescaled to the crater's fresh depth/diameter ratio. Degradation is
linear diffusion, i.e. a 2-D Gaussian blur of the fresh profile with sigma = sqrt(2 kappa t): precomputed once as
a radial look-up table per sigma/D level. Each stamp adds the profile (relative to the pre-impact plain) with an
elliptical outline and low-harmonic rim jitter; craters are stamped largest first so small ones overprint big.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from data_tools.sim.labels import hazardous_crater

TRASK_C = 10**-1.1  # N(>D) = C D^-2 per m² (Trask 1966 equilibrium)
FT_DEPTH = 0.218  # rim-to-floor depth / D of the F&T profile
R_MAX = 4.0  # LUT domain in crater radii
LUT_STEP = 0.005
SIGMA_LEVELS = np.array(
    [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.15, 0.18, 0.2, 0.25, 0.3, 0.35], np.float64
)
JITTER_K = (2, 3, 4, 5)


def ft_profile(r: np.ndarray) -> np.ndarray:
    """Fresh simple-crater height in units of D at r = distance / radius (Fassett & Thomson 2014, eq. 4)."""
    r = np.abs(np.asarray(r, np.float64))
    inner = -0.228809953 + 0.227533882 * r + 0.083116795 * r**2 - 0.039499407 * r**3
    outer = 0.188253307 - 0.187050452 * r + 0.01844746 * r**2 + 0.01505647 * r**3
    h = np.where(r <= 0.2, -0.181, np.where(r <= 0.98, inner, np.where(r <= 1.5, outer, 0.0)))
    return h


@functools.lru_cache(maxsize=1)
def profile_lut() -> dict[str, np.ndarray]:
    """Radial profiles (units of D) of the fresh crater blurred by sigma/D for each level in SIGMA_LEVELS.

    Blurred on a 625² raster spanning ±4 R with an exact Gaussian transfer function (FFT), then read along
    the centre row. Also returns, per level, the rim-to-floor depth, rim height and the radius beyond which the
    profile is negligible (the stamp window).
    """
    n = 625  # 5^4: a fast FFT size
    half = R_MAX
    xs = np.linspace(-half, half, n)
    px = xs[1] - xs[0]  # in radii
    rr = np.hypot(xs[:, None], xs[None, :])
    fresh = ft_profile(rr)
    spec = np.fft.rfft2(fresh)
    ky = np.fft.fftfreq(n, d=px)
    kx = np.fft.rfftfreq(n, d=px)
    k2 = ky[:, None] ** 2 + kx[None, :] ** 2
    grid = np.arange(0.0, R_MAX + 1e-9, LUT_STEP)
    centre = n // 2
    table, depth, rim, extent = [], [], [], []
    for s in SIGMA_LEVELS:
        sig_r = 2.0 * s  # sigma in radii (sigma/D * D / R)
        blurred = np.fft.irfft2(spec * np.exp(-2.0 * np.pi**2 * sig_r**2 * k2), s=(n, n))
        row = blurred[centre, centre:]
        prof = np.interp(grid, xs[centre:], row)
        table.append(prof)
        depth.append(prof.max() - prof[0])
        rim.append(prof.max())
        big = np.nonzero(np.abs(prof) > 2e-4)[0]
        extent.append(grid[big[-1]] + 0.05 if big.size else 1.5)
    return {
        "grid": grid,
        "table": np.array(table, np.float32),
        "depth": np.array(depth),  # rim-to-floor / D
        "rim": np.array(rim),
        "extent": np.minimum(np.array(extent), R_MAX),
    }


def level_of(sigma_over_d: np.ndarray) -> np.ndarray:
    """Nearest LUT level for each sigma/D."""
    s = np.asarray(sigma_over_d, np.float64)
    return np.abs(s[..., None] - SIGMA_LEVELS).argmin(-1)


def sample_power_law(c: float, b: float, d_min: float, d_max: float, area: float, rng: np.random.Generator):
    """Diameters of a truncated power law N(>D) = c D^-b on [d_min, d_max] over `area` (inverse CDF), desc."""
    if d_max <= d_min or c <= 0 or area <= 0:
        return np.zeros(0)
    lo, hi = d_min**-b, d_max**-b
    n = rng.poisson(c * area * (lo - hi))
    u = rng.random(n)
    return np.sort((lo - u * (lo - hi)) ** (-1.0 / b))[::-1]


def crater_table(
    diameters: np.ndarray,
    xy: np.ndarray,
    params: dict,
    rng: np.random.Generator,
    clearance: float,
    force_fresh: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-crater shape parameters: degradation, depth, ellipse, rim jitter, hazard flag.

    force_fresh: optional bool per crater, fresh regardless of the family's fresh fraction.
    """
    n = len(diameters)
    lut = profile_lut()
    fresh = rng.random(n) < float(params["fresh_fraction"])
    if force_fresh is not None:
        fresh |= np.asarray(force_fresh, bool)
    lo, hi = params["degraded_sigma"]
    sigma = np.where(fresh, rng.uniform(0.0, 0.03, n), rng.uniform(lo, hi, n))
    dd_lo, dd_hi = params["fresh_depth_ratio"]
    dd = rng.uniform(dd_lo, dd_hi, n)  # fresh depth/diameter, sets the vertical scale of the profile
    level = level_of(sigma)
    vscale = dd / FT_DEPTH
    depth = diameters * vscale * lut["depth"][level]  # rim-to-floor after degradation, metres
    e_lo, e_hi = params["ellipticity"]
    jit = float(params["rim_jitter"])
    return {
        "x": xy[:, 0].astype(np.float64),
        "y": xy[:, 1].astype(np.float64),
        "diameter": diameters.astype(np.float64),
        "sigma_over_d": SIGMA_LEVELS[level],
        "level": level.astype(np.int64),
        "vscale": vscale,
        "depth": depth,
        "rim_height": diameters * vscale * lut["rim"][level],
        "axis_ratio": rng.uniform(e_lo, e_hi, n),
        "angle": rng.uniform(0.0, np.pi, n),
        "jitter": rng.normal(0.0, jit / 2.0, (n, len(JITTER_K), 2)),
        "fresh": sigma < 0.035,
        "hazard": hazardous_crater(depth, clearance),
    }


def planted_table(items: list[dict], clearance: float) -> dict[str, np.ndarray]:
    """Crater table from explicit x, y, diameter, depth (rim-to-floor, m) and optional sigma_over_d."""
    n = len(items)
    lut = profile_lut()
    d = np.array([c["diameter"] for c in items], np.float64)
    level = level_of(np.array([c.get("sigma_over_d", 0.0) for c in items], np.float64)).astype(np.int64)
    depth = np.array([c["depth"] for c in items], np.float64)
    vscale = depth / (d * lut["depth"][level]) if n else np.zeros(0)
    return {
        "x": np.array([c["x"] for c in items], np.float64),
        "y": np.array([c["y"] for c in items], np.float64),
        "diameter": d,
        "sigma_over_d": SIGMA_LEVELS[level],
        "level": level,
        "vscale": vscale,
        "depth": depth,
        "rim_height": d * vscale * lut["rim"][level],
        "axis_ratio": np.ones(n),
        "angle": np.zeros(n),
        "jitter": np.zeros((n, len(JITTER_K), 2)),
        "fresh": SIGMA_LEVELS[level] < 0.035,
        "hazard": hazardous_crater(depth, clearance),
    }


JITTER_SAMPLES = 1024


def jitter_luts(coef: np.ndarray) -> np.ndarray:
    """Rim-radius modulation 1 + Σ a_k cos kφ + b_k sin kφ (k = 2..5) of every crater over φ: (n, samples)."""
    phi = np.arange(JITTER_SAMPLES) * (2 * np.pi / JITTER_SAMPLES)
    mod = np.ones((len(coef), JITTER_SAMPLES))
    for j, k in enumerate(JITTER_K):
        mod += coef[:, j, 0:1] * np.cos(k * phi)[None] + coef[:, j, 1:2] * np.sin(k * phi)[None]
    return mod.astype(np.float32)


def local_radius(
    dx: np.ndarray, dy: np.ndarray, radius: float, angle: float, axis_ratio: float, lut: np.ndarray | None
) -> np.ndarray:
    """Elliptical, rim-jittered normalised radius r/R at offsets dx (1, w), dy (h, 1) from the centre.

    lut: the crater's rim modulation over the polar angle (None = a plain ellipse)."""
    ca, sa = float(np.cos(angle)), float(np.sin(angle))
    u = np.ascontiguousarray(dx * ca + dy * sa, dtype=np.float32)
    v = np.ascontiguousarray((dy * ca - dx * sa) * (1.0 / axis_ratio), dtype=np.float32)
    rho, ang = cv2.cartToPolar(u, v)  # SIMD magnitude and angle: no per-texel arctan in numpy
    if lut is None:
        return rho * np.float32(1.0 / radius)
    k = np.minimum((ang * np.float32(JITTER_SAMPLES / (2 * np.pi))).astype(np.int32), JITTER_SAMPLES - 1)
    return rho / (lut[k] * np.float32(radius))


def stamp(
    height: np.ndarray,
    texel: float,
    origin: tuple[float, float],
    table: dict[str, np.ndarray],
    crater_id: np.ndarray,
    neg_margin: np.ndarray,
    albedo_gain: np.ndarray | None = None,
    ejecta_albedo: float = 0.0,
    rows: np.ndarray | None = None,
) -> None:
    """Add craters `rows` of `table` (default all) to `height` in place, largest first, baking ids, margins.

    crater_id: the youngest crater whose rim crest (r/R <= 1) contains the texel (the label overlap rule);
    ids are table row + 1. neg_margin: max over hazardous craters of (1 - r/R) R, metres, clipped to ±5 cm
    (> 0 = inside the rim). albedo_gain: multiplied by the bright ejecta halo of fresh craters.
    """
    lut = profile_lut()
    n_grid = len(lut["grid"])
    n = height.shape[0]
    rows = np.arange(len(table["diameter"])) if rows is None else np.asarray(rows)
    order = rows[np.argsort(-table["diameter"][rows], kind="stable")]
    luts = jitter_luts(table["jitter"][order])
    for slot, i in enumerate(order):
        radius = 0.5 * float(table["diameter"][i])
        level = int(table["level"][i])
        ext = float(lut["extent"][level]) * radius * 1.05
        x0, y0 = table["x"][i] - origin[0], table["y"][i] - origin[1]
        j0, j1 = max(int((x0 - ext) / texel), 0), min(int((x0 + ext) / texel) + 2, n)
        i0, i1 = max(int((y0 - ext) / texel), 0), min(int((y0 + ext) / texel) + 2, n)
        if j0 >= j1 or i0 >= i1:
            continue
        dx = ((np.arange(j0, j1, dtype=np.float32) + 0.5) * np.float32(texel) - np.float32(x0))[None, :]
        dy = ((np.arange(i0, i1, dtype=np.float32) + 0.5) * np.float32(texel) - np.float32(y0))[:, None]
        jit = luts[slot] if radius > 4 * texel else None
        r = local_radius(dx, dy, radius, table["angle"][i], table["axis_ratio"][i], jit)
        # Profile by a 1-row remap: bilinear LUT lookup in one SIMD pass.
        idx = np.minimum(r * np.float32(1.0 / LUT_STEP), np.float32(n_grid - 1))
        prof = lut["table"][level : level + 1]
        h = cv2.remap(prof, idx, np.zeros_like(idx), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        win = height[i0:i1, j0:j1]
        win += h * np.float32(table["diameter"][i] * table["vscale"][i])
        inside = r <= 1.0
        crater_id[i0:i1, j0:j1][inside] = i + 1
        if table["hazard"][i]:
            m = (1.0 - r) * np.float32(radius)
            np.clip(m, -0.05, 0.05, out=m)
            np.maximum(neg_margin[i0:i1, j0:j1], m, out=neg_margin[i0:i1, j0:j1])
        if albedo_gain is not None and table["fresh"][i] and ejecta_albedo > 0:
            halo = np.where(r < 0.9, np.float32(0.5), np.exp(-np.maximum(r - 1.0, 0.0) / np.float32(0.7)))
            albedo_gain[i0:i1, j0:j1] *= 1.0 + np.float32(ejecta_albedo) * halo
