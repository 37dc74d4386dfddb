"""Resizing and joint augmentation of (rgb, depth, label) arrays.

Resize rules: RGB bilinear when enlarging, INTER_AREA when shrinking (both sides no larger); depth and
labels nearest (`INTER_NEAREST_EXACT`, pixel-centre sampling like PIL's NEAREST, so no depth values or
class ids are invented).

Augmentation is off unless configured (`augment: null` in the `reference` recipes, as the reference
code never applies its own). A config dict enables any of:
  hflip: p               horizontal flip with probability p (rgb, depth and label together)
  scale: [lo, hi]        zoom by s ~ U(lo, hi): a window of (H/s, W/s) is resampled back to (H, W);
                         s > 1 zooms in (crop), s < 1 zooms out (the border is padded: rgb 0,
                         depth 0 = no depth, label 255 = ignore)
  crop: true|false       window position uniformly random (true) or centred (false, default)
  brightness: b          rgb *= U(1-b, 1+b)             (RGB only)
  contrast: c            rgb = (rgb-mean)*U(1-c, 1+c)+mean, clipped to [0, 1]  (RGB only)
The random draws come from a numpy Generator seeded by (seed, epoch, index) — `augment_rng` — never
from global state, so a resumed run replays exactly the same augmentations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from luseg import IGNORE_INDEX
from luseg.errors import LusegError

Size = tuple[int, int]  # (H, W)


def resize_rgb(rgb: np.ndarray, size: Size | None) -> np.ndarray:
    """[h,w,3] -> [H,W,3]; INTER_AREA when shrinking, bilinear otherwise."""
    if size is None or rgb.shape[:2] == tuple(size):
        return rgb
    h, w = rgb.shape[:2]
    height, width = size
    shrink = height <= h and width <= w
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def resize_nearest(image: np.ndarray, size: Size | None) -> np.ndarray:
    """Depth or label [h,w] -> [H,W] by nearest neighbour (values are never blended)."""
    if size is None or image.shape[:2] == tuple(size):
        return image
    height, width = size
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST_EXACT)


def augment_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The augmentation stream of one sample in one epoch (independent of workers and batch order)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(epoch), int(index)]))


_KEYS = ("hflip", "scale", "crop", "brightness", "contrast")


@dataclass(frozen=True)
class Augment:
    """A joint augmentation; build it with `Augment.from_config`."""

    hflip: float = 0.0
    scale: tuple[float, float] | None = None
    crop: bool = False
    brightness: float = 0.0
    contrast: float = 0.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> Augment | None:
        """None (off) for a null or empty config; LusegError for an unknown key or a bad value."""
        if not cfg:
            return None
        if not isinstance(cfg, Mapping):
            raise LusegError(f"data.augment: expected a mapping or null, got {cfg!r}")
        unknown = sorted(set(cfg) - set(_KEYS))
        if unknown:
            raise LusegError(f"data.augment: unknown key(s) {', '.join(unknown)} (known: {', '.join(_KEYS)})")
        hflip = _fraction(cfg.get("hflip", 0.0), "hflip", upper=1.0)
        scale = cfg.get("scale")
        if scale is not None:
            if not (isinstance(scale, list | tuple) and len(scale) == 2):
                raise LusegError(f"data.augment.scale: expected [lo, hi], got {scale!r}")
            lo, hi = (float(v) for v in scale)
            if not 0 < lo <= hi:
                raise LusegError(f"data.augment.scale: need 0 < lo <= hi, got {scale!r}")
            scale = (lo, hi)
        crop = cfg.get("crop", False)
        if not isinstance(crop, bool):
            raise LusegError(f"data.augment.crop: expected true or false, got {crop!r}")
        brightness = _fraction(cfg.get("brightness", 0.0), "brightness", upper=1.0)
        contrast = _fraction(cfg.get("contrast", 0.0), "contrast", upper=1.0)
        return cls(hflip, scale, crop, brightness, contrast)

    def __call__(
        self, rgb: np.ndarray, depth: np.ndarray, label: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """rgb float32 [H,W,3] in [0,1], depth float32 [H,W], label uint8 [H,W] -> same shapes."""
        if self.scale is not None:
            rgb, depth, label = self._scale_crop(rgb, depth, label, rng)
        if self.hflip > 0 and rng.random() < self.hflip:
            rgb, depth, label = rgb[:, ::-1], depth[:, ::-1], label[:, ::-1]
        if self.brightness > 0:
            rgb = rgb * np.float32(rng.uniform(1 - self.brightness, 1 + self.brightness))
        if self.contrast > 0:
            factor = np.float32(rng.uniform(1 - self.contrast, 1 + self.contrast))
            mean = np.float32(rgb.mean())
            rgb = (rgb - mean) * factor + mean
        if self.brightness > 0 or self.contrast > 0:
            rgb = np.clip(rgb, 0.0, 1.0)
        return np.ascontiguousarray(rgb), np.ascontiguousarray(depth), np.ascontiguousarray(label)

    def _scale_crop(
        self, rgb: np.ndarray, depth: np.ndarray, label: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lo, hi = self.scale  # type: ignore[misc]
        s = float(rng.uniform(lo, hi))
        h, w = label.shape
        wh, ww = max(1, round(h / s)), max(1, round(w / s))
        if self.crop:
            y0 = int(rng.integers(min(0, h - wh), max(0, h - wh) + 1))
            x0 = int(rng.integers(min(0, w - ww), max(0, w - ww) + 1))
        else:
            y0, x0 = (h - wh) // 2, (w - ww) // 2
        box = (y0, x0, wh, ww)
        size = (h, w)
        return (
            resize_rgb(_window(rgb, box, 0.0), size),
            resize_nearest(_window(depth, box, 0.0), size),
            resize_nearest(_window(label, box, IGNORE_INDEX), size),
        )


def _window(image: np.ndarray, box: tuple[int, int, int, int], fill: float) -> np.ndarray:
    """The (wh, ww) window at (y0, x0), which may reach outside the image (filled with `fill`)."""
    y0, x0, wh, ww = box
    h, w = image.shape[:2]
    if y0 >= 0 and x0 >= 0 and y0 + wh <= h and x0 + ww <= w:
        return image[y0 : y0 + wh, x0 : x0 + ww]
    out = np.full((wh, ww, *image.shape[2:]), fill, image.dtype)
    ys, xs, ye, xe = max(0, y0), max(0, x0), min(h, y0 + wh), min(w, x0 + ww)
    if ys < ye and xs < xe:
        out[ys - y0 : ye - y0, xs - x0 : xe - x0] = image[ys:ye, xs:xe]
    return out


def _fraction(value: Any, key: str, upper: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise LusegError(f"data.augment.{key}: expected a number, got {value!r}") from None
    if not 0 <= v <= upper:
        raise LusegError(f"data.augment.{key}: must be in [0, {upper:g}], got {value!r}")
    return v
