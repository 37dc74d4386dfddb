"""Heightfield tiles and the fractal regolith.

A `Terrain` is a fine tile (2.5 cm texels, where craters and rocks live) embedded in a coarse far-field tile
(0.5 m texels, hundreds of metres) so the fine tile's edge never becomes a false horizon. Both carry the
same self-affine fBm: the coarse tile holds the wavelengths above `crossover_m`, the fine tile the ones below,
with complementary spectral filters so the sum has the single power law P(k) ∝ k^-(2H+2) everywhere.
Layers used by the renderer are baked next to the height (gradient, albedo, sun-lit fraction; label margins and
instance ids for the fine tile), so depth, shading and labels all come from one geometry.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

from data_tools.sim import shadows


@dataclass
class Tile:
    """A square heightfield; texel (i, j) is centred at world (x0 + (j + 0.5) texel, y0 + (i + 0.5) texel)."""

    height: np.ndarray  # float32 (N, N), metres, z up
    texel: float
    origin: tuple[float, float] = (0.0, 0.0)
    albedo: np.ndarray | None = None  # float32 (N, N)
    layers: np.ndarray | None = None  # float32 (N, N, 4): dh/dx, dh/dy, albedo, lit fraction (after bake)
    gradient: np.ndarray | None = None  # float32 (N, N, 2): dh/dx, dh/dy (after bake; half the lookup work)

    @property
    def size(self) -> int:
        return int(self.height.shape[0])

    @property
    def extent(self) -> float:
        return self.size * self.texel

    def pixel(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World x, y -> float32 texel coordinates for cv2.remap (texel centres at integers)."""
        s = 1.0 / self.texel
        mx = ((x - self.origin[0]) * s - 0.5).astype(np.float32)
        my = ((y - self.origin[1]) * s - 0.5).astype(np.float32)
        return mx, my

    def inside(self, x: np.ndarray, y: np.ndarray, margin: float = 0.0) -> np.ndarray:
        lo_x, lo_y = self.origin[0] + margin, self.origin[1] + margin
        hi_x, hi_y = self.origin[0] + self.extent - margin, self.origin[1] + self.extent - margin
        return (x >= lo_x) & (x <= hi_x) & (y >= lo_y) & (y <= hi_y)

    def bake(self, sun_azimuth: float, sun_elevation: float, penumbra: bool = True) -> None:
        """Gradient, albedo and the hard-shadow lit fraction for one sun, stacked for one remap per frame."""
        gx, gy = gradient(self.height, self.texel)
        lit = shadows.lit_fraction(self.height, self.texel, sun_azimuth, sun_elevation, penumbra=penumbra)
        albedo = self.albedo if self.albedo is not None else np.full_like(self.height, 0.12)
        self.layers = cv2.merge([gx, gy, albedo.astype(np.float32), lit])  # interleaves faster than np.stack
        self.gradient = cv2.merge([gx, gy])


@dataclass
class Terrain:
    """Everything the renderer needs for one terrain: tiles, label layers, object tables, sun."""

    fine: Tile
    coarse: Tile | None = None
    far_height: float = 0.0
    labels: np.ndarray | None = None  # float32 (N, N, 2): positive / negative margin, > 0 inside the object
    rock_id: np.ndarray | None = None  # int32 (N, N), 0 = none, k = rocks row k - 1
    crater_id: np.ndarray | None = None  # int32 (N, N), youngest crater whose rim contains the texel
    ground: np.ndarray | None = None  # float32 (N, N) smoothed bare ground the rover drives on
    rocks: dict[str, np.ndarray] = field(default_factory=dict)
    craters: dict[str, np.ndarray] = field(default_factory=dict)
    detail: np.ndarray | None = None  # float32 (M, M, 3) tiled sub-texel texture: albedo, dh/dx, dh/dy
    detail_texel: float = 0.00625
    sun: tuple[float, float] | None = None  # (azimuth, elevation) in radians
    _label_maps: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def label_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-texel class (uint8) from the margins, and a flag for texels whose 3x3 neighbourhood mixes
        classes: elsewhere the bilinear margins cannot change sign, so a nearest lookup gives the same label."""
        if self._label_maps is None:
            pos, neg = self.labels[..., 0], self.labels[..., 1]
            cls = np.where(pos > 0, 2, np.where(neg > 0, 1, 0)).astype(np.uint8)
            k = np.ones((3, 3), np.uint8)
            edge = (cv2.dilate(cls, k) != cv2.erode(cls, k)).astype(np.uint8)
            self._label_maps = (cls, edge)
        return self._label_maps

    def bake(self, sun_azimuth: float, sun_elevation: float, penumbra: bool = True) -> None:
        self.sun = (float(sun_azimuth), float(sun_elevation))
        self.fine.bake(sun_azimuth, sun_elevation, penumbra=penumbra)
        if self.coarse is not None:  # far field: 0.25 m texels are wider than any penumbra there
            self.coarse.bake(sun_azimuth, sun_elevation, penumbra=False)

    def ensure_labels(self) -> None:
        """Empty label layers / id maps for a terrain built by hand (tests, planted objects)."""
        n = self.fine.size
        if self.labels is None:
            self.labels = np.full((n, n, 2), -1.0, np.float32)
        if self.rock_id is None:
            self.rock_id = np.zeros((n, n), np.int32)
        if self.crater_id is None:
            self.crater_id = np.zeros((n, n), np.int32)


def gradient(h: np.ndarray, texel: float) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference dh/dx (along columns) and dh/dy (along rows)."""
    k = 0.5 / texel
    gx = cv2.Sobel(h, cv2.CV_32F, 1, 0, ksize=1, scale=k, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(h, cv2.CV_32F, 0, 1, ksize=1, scale=k, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


def flat_tile(size: int, texel: float, height: float = 0.0, albedo: float = 0.12) -> Tile:
    """A perfectly flat tile (tests, pinhole checks)."""
    h = np.full((size, size), height, np.float32)
    return Tile(height=h, texel=texel, albedo=np.full((size, size), albedo, np.float32))


# ---------------------------------------------------------------------------------------------- fractal relief


def _radial_k(n: int, texel: float) -> np.ndarray:
    """|k| in cycles/m on the rfft2 grid of an n x n tile."""
    ky = np.fft.fftfreq(n, d=texel).astype(np.float32)
    kx = np.fft.rfftfreq(n, d=texel).astype(np.float32)
    return np.sqrt(ky[:, None] ** 2 + kx[None, :] ** 2)


def _lowpass(k: np.ndarray, k_cross: float) -> np.ndarray:
    """Smooth power split at the crossover: w (coarse share) + (1 - w) (fine share) = 1."""
    return 1.0 / (1.0 + (k / k_cross) ** 8)


def fbm(
    n: int,
    texel: float,
    hurst: float,
    rng: np.random.Generator,
    k_cross: float | None = None,
    part: str = "all",
) -> np.ndarray:
    """Unit-PSD fBm sample: amplitude k^-(H+1)/texel (so grids of any texel share one physical PSD).

    part: "all", "low" (wavelengths above 1/k_cross) or "high" (below), with complementary filters.
    """
    white = rng.standard_normal((n, n), dtype=np.float32)
    spec = np.fft.rfft2(white)
    k = _radial_k(n, texel)
    k[0, 0] = np.inf  # no mean
    amp = k ** (-(hurst + 1.0)) / texel
    if part != "all":
        w = _lowpass(k, k_cross)
        amp *= np.sqrt(w if part == "low" else 1.0 - w)
    spec *= amp
    return np.fft.irfft2(spec, s=(n, n)).astype(np.float32)


@functools.lru_cache(maxsize=64)
def structure_unit(hurst: float, k_min: float, k_max: float, lag: float = 1.0) -> float:
    """E[(h(x+lag) - h(x))^2] of the unit-PSD fBm, 2 ∫ P(k) (1 - J0(2π k lag)) d²k, by quadrature."""
    k = np.geomspace(k_min, k_max, 4000)
    th = np.linspace(0.0, np.pi, 129)
    j0 = np.trapezoid(np.cos(2 * np.pi * k[:, None] * lag * np.sin(th)[None]), th, axis=1) / np.pi
    integrand = 2 * np.pi * k ** (-(2 * hurst + 1.0)) * (1.0 - j0)
    return float(2.0 * np.trapezoid(integrand, k))


def fbm_scale(nu_1m: float, hurst: float, k_min: float, k_max: float) -> float:
    """Factor that gives the unit-PSD fBm an RMS height difference `nu_1m` at 1 m lag."""
    return nu_1m / np.sqrt(structure_unit(round(hurst, 6), k_min, k_max))


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def edge_taper(n: int, width_texels: float) -> np.ndarray:
    """1 in the interior, 0 on the border, smooth over `width_texels` (separable outer product)."""
    d = np.minimum(np.arange(n), np.arange(n)[::-1]).astype(np.float32)
    w = smoothstep(d / max(width_texels, 1.0)).astype(np.float32)
    return w[:, None] * w[None, :]


def relief(
    fine_size: int,
    texel: float,
    coarse_size: int,
    coarse_texel: float,
    hurst: float,
    nu_1m: float,
    crossover_m: float,
    taper_m: float,
    rng_coarse: np.random.Generator,
    rng_fine: np.random.Generator,
) -> tuple[Tile, np.ndarray]:
    """The coarse far-field tile (centred on the fine one) and the fine tile's bare fBm height."""
    k_cross = 1.0 / crossover_m
    k_min = 1.0 / (coarse_size * coarse_texel)
    k_max = np.sqrt(2.0) * 0.5 / texel
    scale = fbm_scale(nu_1m, hurst, k_min, k_max)
    fine_extent = fine_size * texel
    coarse_extent = coarse_size * coarse_texel
    c0 = 0.5 * (fine_extent - coarse_extent)
    coarse_h = fbm(coarse_size, coarse_texel, hurst, rng_coarse, k_cross, "low") * scale
    # The mean plane at the rover start is 0; the far edge fades to that plane (the last range sample).
    coarse_h -= float(coarse_h.mean())
    coarse_h *= edge_taper(coarse_size, 0.08 * coarse_size)
    coarse = Tile(height=coarse_h.astype(np.float32), texel=coarse_texel, origin=(c0, c0))
    # Resample the coarse relief onto the fine grid: fine texel centre (j + .5) texel -> coarse coordinate.
    a = texel / coarse_texel
    b = (0.5 * texel - c0) / coarse_texel - 0.5
    m = np.array([[a, 0.0, b], [0.0, a, b]], np.float64)
    base = cv2.warpAffine(
        coarse_h,
        m,
        (fine_size, fine_size),
        flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    detail = fbm(fine_size, texel, hurst, rng_fine, k_cross, "high") * scale
    detail *= edge_taper(fine_size, taper_m / texel)
    return coarse, (base + detail).astype(np.float32)


def noise_field(n: int, rng: np.random.Generator, slope: float = 1.0) -> np.ndarray:
    """Zero-mean unit-std pink-ish noise (amplitude ∝ k^-slope) for albedo variation, float32."""
    white = rng.standard_normal((n, n), dtype=np.float32)
    spec = np.fft.rfft2(white)
    k = _radial_k(n, 1.0 / n)
    k[0, 0] = np.inf
    spec *= k ** (-slope)
    out = np.fft.irfft2(spec, s=(n, n)).astype(np.float32)
    out /= max(float(out.std()), 1e-12)
    return out


def albedo_map(n: int, base: float, rel_noise: float, rng: np.random.Generator, sub: int = 2) -> np.ndarray:
    """Regolith albedo with low-amplitude multi-scale variation, no tiling."""
    m = max(n // sub, 8)
    noise = noise_field(m, rng, slope=0.9)
    if m != n:
        noise = cv2.resize(noise, (n, n), interpolation=cv2.INTER_LINEAR)
    return (base * (1.0 + rel_noise * np.clip(noise, -2.5, 2.5))).astype(np.float32)


def detail_texture(size: int, rng: np.random.Generator, slope_deg: float = 8.0) -> np.ndarray:
    """Tileable sub-texel texture for the near field: relative albedo and bump gradients (M, M, 3).

    Sampled with wrap-around at `Terrain.detail_texel` (6.25 mm: a 3.2 m period), and faded out by distance,
    so the repeat is never seen side by side with itself at the same scale.
    """
    a = noise_field(size, rng, slope=0.6)
    h = noise_field(size, rng, slope=1.6)
    gx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) * 0.5
    gy = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) * 0.5
    g = np.tan(np.radians(slope_deg)) / max(float(np.sqrt((gx**2 + gy**2).mean())), 1e-12)
    return np.ascontiguousarray(np.stack([0.08 * np.clip(a, -3, 3), gx * g, gy * g], -1), dtype=np.float32)


def remap_points(
    img: np.ndarray,
    mx: np.ndarray,
    my: np.ndarray,
    interp: int = cv2.INTER_LINEAR,
    border: int = cv2.BORDER_REPLICATE,
    value: float = 0.0,
) -> np.ndarray:
    """cv2.remap at arbitrary points (any shape): returns shape mx.shape (+ channels).

    cv2.remap needs maps under 32767 rows/cols, so 1-D point lists are padded and folded into rows of 1024.
    """
    shape = mx.shape
    mx = np.asarray(mx, np.float32).reshape(-1)
    my = np.asarray(my, np.float32).reshape(-1)
    n = mx.size
    channels = img.shape[2:] if img.ndim == 3 else ()
    if n == 0:
        return np.zeros((*shape, *channels), img.dtype)
    width = 1024
    rows = -(-n // width)
    pad = rows * width - n
    if pad:
        mx = np.concatenate([mx, np.zeros(pad, np.float32)])
        my = np.concatenate([my, np.zeros(pad, np.float32)])
    out = cv2.remap(
        img, mx.reshape(rows, width), my.reshape(rows, width), interp, borderMode=border, borderValue=value
    )
    return out.reshape(rows * width, *channels)[:n].reshape(*shape, *channels)
