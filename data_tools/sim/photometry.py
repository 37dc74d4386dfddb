"""Regolith photometry and the camera's image chain.

Reflectance: lunar-Lambert (McEwen 1991; L(g) as in USGS ISIS `LunarLambertMcEwen`) by default, or a Hapke
(2002 IMSA + 1984 macroscopic roughness) table over (mu0, mu, cos g) as an option; a shadow-hiding opposition
surge; hard shadows (lit fraction baked per terrain and sun); a small fill term standing for light scattered
from sunlit terrain. No atmosphere: the sky is black. Camera: auto-exposure on the median lit regolith (bounded
to an EV range around a reference exposure, so a lower sun still gives a darker image), vignetting, a Gaussian
PSF, white balance, shot/read noise with PRNU and row pattern noise, a soft highlight shoulder, sRGB encoding.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from data_tools.sim.camera import Intrinsics
from data_tools.sim.render import Geometry
from data_tools.sim.terrain import Terrain, remap_points

REF_ALBEDO = 0.12  # albedo of the reference surface that sets the reference exposure


def sun_vector(azimuth: float, elevation: float) -> np.ndarray:
    """Unit vector toward the sun; azimuth from +x toward +y."""
    ce = np.cos(elevation)
    return np.array([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)])


def lunar_lambert_l(g_deg: np.ndarray) -> np.ndarray:
    """McEwen's empirical L(g), clamped to [0, 1]."""
    g = np.asarray(g_deg, np.float32)
    return np.clip(1.0 - 0.019 * g + 2.42e-4 * g * g - 1.46e-6 * g * g * g, 0.0, 1.0)


def lunar_lambert(mu0: np.ndarray, mu: np.ndarray, g_deg: np.ndarray) -> np.ndarray:
    """I/F per unit albedo: 2 L(g) mu0 / (mu0 + mu) + (1 - L(g)) mu0 (0 where the sun is below the facet)."""
    mu0 = np.maximum(mu0, 0.0)
    mu = np.maximum(mu, 1e-3)
    lg = lunar_lambert_l(g_deg)
    return 2.0 * lg * mu0 / (mu0 + mu + 1e-6) + (1.0 - lg) * mu0


def opposition(g_rad: np.ndarray, b0: float, h: float) -> np.ndarray:
    """Shadow-hiding opposition surge factor 1 + B0 / (1 + tan(g/2) / h)."""
    return 1.0 + b0 / (1.0 + np.tan(0.5 * g_rad) / h)


# ------------------------------------------------------------------------------------------------- Hapke


def _hapke_h(x: np.ndarray, w: float) -> np.ndarray:
    gamma = np.sqrt(1.0 - w)
    r0 = (1.0 - gamma) / (1.0 + gamma)
    x = np.maximum(x, 1e-6)
    return 1.0 / (1.0 - w * x * (r0 + (1.0 - 2.0 * r0 * x) / 2.0 * np.log((1.0 + x) / x)))


def _roughness(i: np.ndarray, e: np.ndarray, psi: np.ndarray, theta: float):
    """Hapke 1984 macroscopic roughness: effective mu0e, mue and shadowing S(i, e, psi)."""
    if theta <= 0:
        return np.cos(i), np.cos(e), np.ones_like(i)
    tt = np.tan(theta)
    chi = 1.0 / np.sqrt(1.0 + np.pi * tt * tt)

    def e1(x):
        return np.exp(-2.0 / (np.pi * tt * np.tan(np.maximum(x, 1e-6))))

    def e2(x):
        return np.exp(-1.0 / (np.pi * tt * tt * np.tan(np.maximum(x, 1e-6)) ** 2))

    def eta(x):
        return chi * (np.cos(x) + np.sin(x) * tt * e2(x) / (2.0 - e1(x)))

    f = np.exp(-2.0 * np.tan(np.minimum(psi, np.pi - 1e-6) / 2.0))
    s2 = np.sin(psi / 2.0) ** 2
    le = i <= e
    # i <= e
    den_a = 2.0 - e1(e) - (psi / np.pi) * e1(i)
    mu0e_a = chi * (np.cos(i) + np.sin(i) * tt * (np.cos(psi) * e2(e) + s2 * e2(i)) / den_a)
    mue_a = chi * (np.cos(e) + np.sin(e) * tt * (e2(e) - s2 * e2(i)) / den_a)
    # e < i
    den_b = 2.0 - e1(i) - (psi / np.pi) * e1(e)
    mu0e_b = chi * (np.cos(i) + np.sin(i) * tt * (e2(i) - s2 * e2(e)) / den_b)
    mue_b = chi * (np.cos(e) + np.sin(e) * tt * (np.cos(psi) * e2(i) + s2 * e2(e)) / den_b)
    mu0e = np.where(le, mu0e_a, mu0e_b)
    mue = np.where(le, mue_a, mue_b)
    base = (mue / eta(e)) * (np.cos(i) / eta(i)) * chi
    s_a = base / (1.0 - f + f * chi * np.cos(i) / eta(i))
    s_b = base / (1.0 - f + f * chi * np.cos(e) / eta(e))
    return mu0e, mue, np.where(le, s_a, s_b)


def hapke_reflectance(mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray, p: dict) -> np.ndarray:
    """I/F = π r of the Hapke IMSA model with shadow-hiding opposition and macroscopic roughness."""
    w, b, c = float(p["w"]), float(p["b"]), float(p["c"])
    bs0, hs, phi = float(p["bs0"]), float(p["hs"]), float(p["phi"])
    theta = np.radians(float(p["theta_bar_deg"]))
    mu0 = np.clip(mu0, 1e-4, 1.0)
    mu = np.clip(mu, 1e-4, 1.0)
    cos_g = np.clip(cos_g, -1.0, 1.0)
    i, e, g = np.arccos(mu0), np.arccos(mu), np.arccos(cos_g)
    sin_ie = np.sin(i) * np.sin(e)
    cos_psi = np.where(sin_ie > 1e-6, (cos_g - mu0 * mu) / np.maximum(sin_ie, 1e-6), 1.0)
    psi = np.arccos(np.clip(cos_psi, -1.0, 1.0))
    mu0e, mue, s = _roughness(i, e, psi, theta)
    mu0e, mue = np.maximum(mu0e, 1e-4), np.maximum(mue, 1e-4)
    k_phi = -np.log(1.0 - 1.209 * phi ** (2 / 3)) / (1.209 * phi ** (2 / 3))
    pg = (1 + c) / 2 * (1 - b * b) / (1 - 2 * b * cos_g + b * b) ** 1.5 + (1 - c) / 2 * (1 - b * b) / (
        1 + 2 * b * cos_g + b * b
    ) ** 1.5
    bsh = bs0 / (1.0 + np.tan(g / 2.0) / hs)
    hh = _hapke_h(mu0e / k_phi, w) * _hapke_h(mue / k_phi, w)
    r = k_phi * w / (4 * np.pi) * mu0e / (mu0e + mue) * (pg * (1 + bsh) + hh - 1.0) * s
    return np.pi * r


@dataclass(frozen=True)
class HapkeTable:
    """Hapke I/F on a (mu0, mu, cos g) grid, normalised to lunar-Lambert at i = g = 30 deg, e = 0, so the
    albedo layer keeps its meaning; trilinear lookup per pixel."""

    table: np.ndarray  # (n, n, n) float32
    n: int

    @staticmethod
    @functools.lru_cache(maxsize=4)
    def build(params: tuple, n: int = 48) -> HapkeTable:
        p = dict(params)
        grid = np.linspace(0.0, 1.0, n)
        cg = np.linspace(-1.0, 1.0, n)
        m0, m, c = np.meshgrid(grid, grid, cg, indexing="ij")
        t = hapke_reflectance(m0, m, c, p)
        ref = hapke_reflectance(
            np.array(np.cos(np.radians(30))), np.array(1.0), np.array(np.cos(np.radians(30))), p
        )
        ll = lunar_lambert(np.float32(np.cos(np.radians(30))), np.float32(1.0), np.float32(30.0))
        t = np.where(m0 > 0, t, 0.0) * (float(ll) / float(ref))
        return HapkeTable(np.nan_to_num(t).astype(np.float32), n)

    def __call__(self, mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray) -> np.ndarray:
        n = self.n
        coords = [
            np.clip(mu0, 0, 1) * (n - 1),
            np.clip(mu, 0, 1) * (n - 1),
            (np.clip(cos_g, -1, 1) + 1) * 0.5 * (n - 1),
        ]
        lo = [np.minimum(c.astype(np.int64), n - 2) for c in coords]
        fr = [(c - b).astype(np.float32) for c, b in zip(coords, lo)]
        out = np.zeros(mu0.shape, np.float32)
        for corner in range(8):
            bits = [(corner >> k) & 1 for k in range(3)]
            wgt = np.ones(mu0.shape, np.float32)
            for k in range(3):
                wgt *= fr[k] if bits[k] else 1.0 - fr[k]
            out += wgt * self.table[lo[0] + bits[0], lo[1] + bits[1], lo[2] + bits[2]]
        return out


# ------------------------------------------------------------------------------------------------- shading


@dataclass
class Shading:
    """Linear radiance factor (I/F) per valid pixel, with what auto-exposure and tests need."""

    radiance: np.ndarray  # float32 (n,)
    lit: np.ndarray  # float32 (n,) sun-disc fraction at the point
    mu0: np.ndarray  # float32 (n,) cosine of incidence on the shaded normal


def shade(geom: Geometry, terrain: Terrain, fx: float, cfg: dict) -> Shading:
    """Reflected sunlight + fill at every hit point."""
    fine = geom.in_fine
    pts = geom.points
    far = ~fine
    if not far.any():  # every point on the fine tile (most frames): no masked copies
        layers = remap_points(terrain.fine.layers, *terrain.fine.pixel(pts[:, 0], pts[:, 1]))
    else:
        layers = np.empty((geom.index.size, 4), np.float32)
        mx, my = terrain.fine.pixel(pts[fine, 0], pts[fine, 1])
        layers[fine] = remap_points(terrain.fine.layers, mx, my)
        if terrain.coarse is not None and terrain.coarse.layers is not None:
            cx, cy = terrain.coarse.pixel(pts[far, 0], pts[far, 1])
            layers[far] = remap_points(
                terrain.coarse.layers, cx, cy, border=cv2.BORDER_CONSTANT, value=(0.0, 0.0, REF_ALBEDO, 1.0)
            )
        else:
            layers[far] = (0.0, 0.0, REF_ALBEDO, 1.0)
    gx, gy, albedo, lit = layers[:, 0], layers[:, 1], layers[:, 2], layers[:, 3]
    if terrain.detail is not None and fine.any():
        _apply_detail(terrain, geom, fine, fx, gx, gy, albedo)
    inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
    nx, ny, nz = -gx * inv, -gy * inv, inv
    az, el = terrain.sun
    s = sun_vector(az, el).astype(np.float32)
    v = geom.view
    mu0 = nx * s[0] + ny * s[1] + nz * s[2]
    mu = nx * v[:, 0] + ny * v[:, 1] + nz * v[:, 2]
    cos_g = np.clip(v[:, 0] * s[0] + v[:, 1] * s[1] + v[:, 2] * s[2], -1.0, 1.0)
    g = np.arccos(cos_g)
    model = cfg.get("model", "lunar_lambert")
    if model == "lunar_lambert":
        refl = lunar_lambert(mu0, mu, np.degrees(g)) * opposition(
            g, float(cfg["opposition_b0"]), float(cfg["opposition_h"])
        )
    elif model == "hapke":
        table = HapkeTable.build(tuple(sorted((k, float(x)) for k, x in cfg["hapke"].items())))
        refl = table(mu0, mu, cos_g)
    else:
        raise ValueError(f"unknown photometric model {model!r} (lunar_lambert | hapke)")
    direct = albedo * refl * lit
    fill = albedo * float(cfg["fill"]) * np.float32(np.sin(el)) * (0.5 + 0.5 * nz)
    return Shading((direct + fill).astype(np.float32), lit, mu0.astype(np.float32))


def _apply_detail(terrain, geom, fine, fx, gx, gy, albedo) -> None:
    """Sub-texel albedo and bump detail, faded out where a pixel's footprint exceeds the detail scale."""
    foot = geom.dist[fine] / fx  # pixel footprint (m); the detail texel is 6.25 mm, the terrain's 25 mm
    w = np.clip((0.015 - foot) / 0.008, 0.0, 1.0).astype(np.float32)
    near = np.flatnonzero(w > 0)
    if near.size == 0:
        return
    sel = np.flatnonzero(fine)[near]
    p = geom.points[sel]
    inv = 1.0 / terrain.detail_texel
    # Coordinates folded into the texture by whole periods first (fmod is exact, so the texels and weights are
    # the same): cv2.remap takes a slow per-pixel path for every point outside the image, i.e. all of them.
    size = terrain.detail.shape[0]
    mx, my = np.fmod(p[:, 0] * inv, size), np.fmod(p[:, 1] * inv, size)
    det = remap_points(terrain.detail, mx, my, border=cv2.BORDER_WRAP)
    wn = w[near]
    albedo[sel] *= 1.0 + wn * det[:, 0]
    gx[sel] += wn * det[:, 1]
    gy[sel] += wn * det[:, 2]


# ------------------------------------------------------------------------------------------------- camera


def reference_radiance() -> float:
    """I/F of the reference surface (albedo 0.12, sun 45 deg, viewed 30 deg below the horizon, g = 60 deg)."""
    mu0 = np.float32(np.sin(np.radians(45)))
    return float(REF_ALBEDO * lunar_lambert(mu0, np.float32(0.5), np.float32(60.0)))


def exposure_gain(sh: Shading, cfg: dict) -> float:
    """Linear gain mapping the median lit regolith to `target` (auto) or the reference surface (fixed)."""
    target = float(cfg["target"])
    ref = target / reference_radiance()
    bias = 2.0 ** float(cfg.get("exposure_bias_ev", 0.0))
    if cfg.get("exposure", "auto") == "fixed":
        return ref * bias
    lit = (sh.lit > 0.5) & (sh.mu0 > 0.05)
    if lit.sum() < 50:
        return ref * bias
    span = 2.0 ** float(cfg["ev_range"])
    auto = target / max(float(np.median(sh.radiance[lit])), 1e-6)
    return float(np.clip(auto, ref / span, ref * span)) * bias


@functools.lru_cache(maxsize=4)
def _srgb_lut(levels: int = 4096) -> np.ndarray:
    x = np.linspace(0.0, 1.0, levels)
    knee = 0.8  # soft highlight shoulder: sun-facing rock faces roll off instead of clipping hard
    y = np.where(x < knee, x, knee + (1 - knee) * np.tanh((x - knee) / (1 - knee)))
    s = np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.power(y, 1 / 2.4) - 0.055)
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def vignette(intr: Intrinsics, strength: float) -> np.ndarray:
    u = (np.arange(intr.width) + 0.5 - intr.cx) / intr.fx
    v = (np.arange(intr.height) + 0.5 - intr.cy) / intr.fy
    r2 = u[None, :] ** 2 + v[:, None] ** 2
    corner = max(float(r2.max()), 1e-9)
    out = (1.0 - strength * r2 / corner).astype(np.float32)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class SensorPattern:
    """Per-trajectory camera constants: gain map (white balance x PRNU x vignetting) and row pattern noise."""

    gain: np.ndarray  # (H, W, 3) float32
    rows: np.ndarray  # (H, 1, 1) float32 offset

    @classmethod
    def draw(
        cls, intr: Intrinsics, cfg: dict, rng: np.random.Generator, white_balance: np.ndarray | None = None
    ) -> SensorPattern:
        wb = np.ones(3) if white_balance is None else np.asarray(white_balance, np.float64)
        prnu = 1.0 + float(cfg["prnu"]) * rng.standard_normal((intr.height, intr.width, 3), dtype=np.float32)
        rows = float(cfg["row_noise"]) * 0.1 * rng.standard_normal((intr.height, 1, 1), dtype=np.float32)
        vig = vignette(intr, float(cfg["vignetting"]))[..., None]
        gain = prnu * vig * wb.astype(np.float32)[None, None, :]
        return cls(gain.astype(np.float32), rows.astype(np.float32))


def unit_noise(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Zero-mean, unit-variance noise from the sum of two random bytes (triangular distribution).

    At the 1-3 DN level of sensor noise it is indistinguishable from Gaussian and several times cheaper than
    `standard_normal` (which was a third of the image chain's time).
    """
    n = int(np.prod(shape))
    b = np.frombuffer(rng.bytes(2 * n), np.uint8)
    tri = b[:n].astype(np.int16)
    tri += b[n:]
    out = tri.astype(np.float32)
    out -= np.float32(255.0)
    out *= np.float32(1.0 / np.sqrt(2 * (256**2 - 1) / 12.0))
    return out.reshape(shape)


def image(
    geom: Geometry,
    sh: Shading,
    intr: Intrinsics,
    cfg: dict,
    pattern: SensorPattern,
    rng: np.random.Generator,
) -> tuple[np.ndarray, float]:
    """8-bit sRGB image (H, W, 3) and the exposure gain used."""
    gain = exposure_gain(sh, cfg)
    lin = np.zeros(intr.height * intr.width, np.float32)
    lin[geom.index] = sh.radiance * np.float32(gain)
    lin = lin.reshape(intr.height, intr.width)
    sigma = float(cfg["psf_sigma_px"])
    if sigma > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    # Shot + read noise, its level taken from the luminance (one sqrt per pixel, not per channel).
    a, b = float(cfg["shot_noise"]), float(cfg["read_noise"])
    std = np.maximum(lin, 0.0)
    std *= np.float32(a)
    std += np.float32(b * b)
    np.sqrt(std, out=std)
    noise = unit_noise(rng, (intr.height, intr.width, 3))
    noise *= std[..., None]
    noise += pattern.rows
    rgb = lin[..., None] * pattern.gain
    rgb += noise
    rgb *= np.float32(4095.0)
    rgb += np.float32(0.5)
    np.clip(rgb, 0.0, 4095.0, out=rgb)
    return _srgb_lut().take(rgb.astype(np.uint16)), gain
