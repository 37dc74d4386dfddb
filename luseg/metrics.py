"""Segmentation metrics from confusion matrices.

Everything here is computed from integer counts: one int64 C×C confusion matrix per split (rows = ground
truth, columns = prediction), one per scene, and optionally one per image. Metrics are dataset-level
(from the summed matrix), never per-image averages.

Label handling, decided once for every entry point:
- pixels whose *target* equals ``ignore_index`` are dropped, whatever the prediction there;
- any other target outside ``0..C-1`` raises ``ValueError`` (datasets validate labels, so such a value is a
  bug upstream, not something to skip silently);
- a *prediction* outside ``0..C-1`` on a kept pixel also raises ``ValueError`` (an argmax can never produce
  one; the reference's sklearn call would have dropped it silently).

Averaging rules (``average=``), named in every table caption:
- ``"nanmean"`` (this project's default): a NaN per-class value (zero denominator) is left out of the mean; a mean
  over nothing is NaN.
- ``"nan_to_zero"``: the lab-sun baselines' ``np.mean(np.nan_to_num(x))``: NaN counts as 0.
Per-class values stay NaN under both rules; only the means differ.
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from luseg import CLASS_NAMES, IGNORE_INDEX, NUM_CLASSES
from luseg.atomic import atomic_write
from luseg.errors import LusegError

__all__ = [
    "AVERAGES",
    "ConfusionMatrix",
    "SplitCounts",
    "absent_classes",
    "batch_confusion",
    "compute_metrics",
    "per_class_scores",
]

AVERAGES = ("nanmean", "nan_to_zero")
_COUNTS_VERSION = 1


# ----------------------------------------------------------------------------------------------------------
# Counting
# ----------------------------------------------------------------------------------------------------------
def _as_label_tensor(x: Any, name: str) -> torch.Tensor:
    """A tensor of integer class ids (no copy for torch inputs and signed numpy arrays)."""
    if isinstance(x, torch.Tensor):
        t = x
    else:
        a = np.asarray(x)
        if a.dtype.kind not in "iub":
            raise ValueError(f"{name} must hold integer class ids, got numpy dtype {a.dtype}")
        if a.dtype.kind == "u" and a.dtype.itemsize > 1:
            a = a.astype(np.int64)  # torch has only partial support for uint16/32/64
        t = torch.from_numpy(np.ascontiguousarray(a))
    if t.is_floating_point() or t.is_complex():
        raise ValueError(f"{name} must hold integer class ids, got {t.dtype} (take the argmax of the logits)")
    return t


def _check_range(values: torch.Tensor, name: str, num_classes: int, ignore_index: int | None) -> None:
    """Raise ValueError if a kept label is outside 0..C-1 (one device sync for both bounds)."""
    if values.numel() == 0:
        return
    lo, hi = torch.stack(torch.aminmax(values)).tolist()
    if lo < 0 or hi >= num_classes:
        bad = lo if lo < 0 else hi
        extra = (
            f" or the ignore label {ignore_index}" if name == "target" and ignore_index is not None else ""
        )
        raise ValueError(f"{name} holds class id {bad}; expected 0..{num_classes - 1}{extra}")


def _codes(
    pred: Any, target: Any, num_classes: int, ignore_index: int | None, batched: bool
) -> tuple[torch.Tensor, int]:
    """Flat int64 codes C*gt + pred (plus b*C*C when batched) of the kept pixels, and the batch size."""
    p = _as_label_tensor(pred, "pred")
    t = _as_label_tensor(target, "target")
    if batched:
        if p.shape != t.shape or p.dim() < 2:
            raise ValueError(
                f"pred and target must be [B, ...] of the same shape, got {tuple(p.shape)} and {tuple(t.shape)}"
            )
    elif p.numel() != t.numel():
        raise ValueError(f"pred has {p.numel()} elements but target has {t.numel()} ({p.shape} vs {t.shape})")
    batch = p.shape[0] if batched else 1
    # The prediction's device wins: predictions usually come straight from the model.
    t = t.to(device=p.device).reshape(-1).long()
    p = p.reshape(-1).long()
    codes = t * num_classes + p
    if batched:
        per_image = p.numel() // max(batch, 1)
        image = torch.arange(batch, device=p.device).repeat_interleave(per_image)
        codes = codes + image * (num_classes * num_classes)
    if ignore_index is not None:
        keep = t != ignore_index
        t, p, codes = t[keep], p[keep], codes[keep]
    _check_range(t, "target", num_classes, ignore_index)
    _check_range(p, "pred", num_classes, ignore_index)
    return codes, batch


def batch_confusion(
    pred: Any, target: Any, num_classes: int = NUM_CLASSES, ignore_index: int | None = IGNORE_INDEX
) -> np.ndarray:
    """One confusion matrix per image: int64 [B, C, C] for ``pred``/``target`` of shape [B, ...].

    One ``torch.bincount`` over ``(b*C + gt)*C + pred`` for the whole batch, on the tensors' device.
    """
    codes, batch = _codes(pred, target, num_classes, ignore_index, batched=True)
    k = num_classes * num_classes
    counts = torch.bincount(codes, minlength=batch * k)
    return counts.cpu().numpy().astype(np.int64, copy=False).reshape(batch, num_classes, num_classes)


def validated_matrix(matrix: Any, num_classes: int | None = None) -> np.ndarray:
    """An int64 copy of a square, non-negative, integer-valued matrix."""
    m = np.asarray(matrix)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"a confusion matrix must be square [C, C], got shape {m.shape}")
    if num_classes is not None and m.shape[0] != num_classes:
        raise ValueError(f"expected a {num_classes}x{num_classes} confusion matrix, got shape {m.shape}")
    if m.dtype.kind == "f" and not np.all(np.isfinite(m) & (m == np.round(m))):
        raise ValueError("a confusion matrix must hold integer counts")
    if m.dtype.kind not in "iuf":
        raise ValueError(f"a confusion matrix must hold integer counts, got dtype {m.dtype}")
    if np.any(m < 0):
        raise ValueError("a confusion matrix cannot hold negative counts")
    return m.astype(np.int64)


class ConfusionMatrix:
    """Accumulates an int64 [C, C] confusion matrix (rows = ground truth, columns = prediction)."""

    def __init__(self, num_classes: int = NUM_CLASSES, ignore_index: int | None = IGNORE_INDEX) -> None:
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        self.num_classes = num_classes
        self.ignore_index = ignore_index
        self._matrix = np.zeros((num_classes, num_classes), dtype=np.int64)

    @classmethod
    def from_matrix(cls, matrix: Any, ignore_index: int | None = IGNORE_INDEX) -> ConfusionMatrix:
        """Wrap an existing [C, C] count matrix (copied)."""
        m = validated_matrix(matrix)
        cm = cls(m.shape[0], ignore_index)
        cm._matrix = m
        return cm

    @property
    def matrix(self) -> np.ndarray:
        """A copy of the counts, int64 [C, C], rows = ground truth, columns = prediction."""
        return self._matrix.copy()

    def update(self, pred: Any, target: Any) -> ConfusionMatrix:
        """Add one prediction/target pair: torch tensors (any device) or numpy arrays, any shape, same size."""
        codes, _ = _codes(pred, target, self.num_classes, self.ignore_index, batched=False)
        counts = torch.bincount(codes, minlength=self.num_classes**2).cpu().numpy()
        self._matrix += counts.reshape(self.num_classes, self.num_classes)
        return self

    def add_matrix(self, matrix: Any) -> ConfusionMatrix:
        """Add raw counts (e.g. one row of ``batch_confusion``)."""
        self._matrix += validated_matrix(matrix, self.num_classes)
        return self

    def merge(self, other: ConfusionMatrix) -> ConfusionMatrix:
        """Add another matrix's counts in place; returns self."""
        if other.num_classes != self.num_classes:
            raise ValueError(
                f"cannot merge a {other.num_classes}-class matrix into a {self.num_classes}-class one"
            )
        self._matrix += other._matrix
        return self

    def reset(self) -> None:
        self._matrix[...] = 0

    def compute(self, average: str = "nanmean") -> dict[str, float]:
        """Metrics of the accumulated counts (see ``compute_metrics``); default ``nanmean``."""
        return compute_metrics(self._matrix, average=average)

    def __repr__(self) -> str:
        return f"ConfusionMatrix(num_classes={self.num_classes}, pixels={int(self._matrix.sum())})"


# ----------------------------------------------------------------------------------------------------------
# Metrics
# ----------------------------------------------------------------------------------------------------------
def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den as float64, NaN where den == 0 (no warnings)."""
    num = np.asarray(num, dtype=np.float64)
    den = np.asarray(den, dtype=np.float64)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    np.divide(num, den, out=out, where=den != 0)
    return out


def per_class_scores(matrix: Any) -> dict[str, np.ndarray]:
    """Per-class float64 arrays ``acc`` (recall), ``precision``, ``iou``, ``f1``.

    ``matrix`` may be [C, C] or stacked [..., C, C]. A zero denominator gives NaN. F1 = 2TP/(2TP+FP+FN), so it
    is 0 (not NaN) when precision or recall is 0, and NaN only when the class is absent from both ground
    truth and prediction.
    """
    m = np.asarray(matrix, dtype=np.int64)
    tp = np.diagonal(m, axis1=-2, axis2=-1)
    gt = m.sum(axis=-1)
    pr = m.sum(axis=-2)
    return {
        "acc": _ratio(tp, gt),
        "precision": _ratio(tp, pr),
        "iou": _ratio(tp, gt + pr - tp),
        "f1": _ratio(2 * tp, gt + pr),
    }


def class_mean(values: np.ndarray, average: str) -> np.ndarray:
    """Mean over the last axis under an averaging rule; a nanmean over nothing is NaN (no warning)."""
    if average == "nan_to_zero":
        return np.mean(np.nan_to_num(values, nan=0.0), axis=-1)
    finite = ~np.isnan(values)
    count = finite.sum(axis=-1)
    return _ratio(np.where(finite, values, 0.0).sum(axis=-1), count)


def _class_names(num_classes: int) -> tuple[str, ...]:
    return CLASS_NAMES if num_classes == len(CLASS_NAMES) else tuple(f"class{i}" for i in range(num_classes))


def compute_metrics(
    matrix: Any, average: str = "nanmean", *, obstacle_classes: Sequence[int] | None = None
) -> dict[str, float]:
    """The metric dict of one [C, C] confusion matrix.

    Keys, in order: for each class name (background, negative, positive) ``acc_<c>`` (recall),
    ``precision_<c>``, ``iou_<c>``, ``f1_<c>``; then ``mAcc``, ``mIoU``, ``mF1`` over the obstacle classes
    (default: every class but 0, i.e. negative and positive, the paper's convention); ``mAcc_all``,
    ``mIoU_all``, ``mF1_all`` over all classes; ``aAcc`` (pixel accuracy). Values are fractions in [0, 1]
    or NaN. ``average`` is ``"nanmean"`` or ``"nan_to_zero"`` (module docstring).
    """
    if average not in AVERAGES:
        raise ValueError(f"average must be one of {AVERAGES}, got {average!r}")
    m = validated_matrix(matrix)
    c = m.shape[0]
    obstacles = list(range(1, c)) if obstacle_classes is None else list(obstacle_classes)
    if not obstacles or any(not 0 <= k < c for k in obstacles):
        raise ValueError(f"obstacle_classes must be class ids in 0..{c - 1}, got {obstacle_classes}")
    scores = per_class_scores(m)
    out: dict[str, float] = {}
    for i, name in enumerate(_class_names(c)):
        for key in ("acc", "precision", "iou", "f1"):
            out[f"{key}_{name}"] = float(scores[key][i])
    for key, label in (("acc", "mAcc"), ("iou", "mIoU"), ("f1", "mF1")):
        out[label] = float(class_mean(scores[key][obstacles], average))
    for key, label in (("acc", "mAcc_all"), ("iou", "mIoU_all"), ("f1", "mF1_all")):
        out[label] = float(class_mean(scores[key], average))
    out["aAcc"] = float(_ratio(np.trace(m), m.sum()))
    return out


def absent_classes(matrix: Any) -> list[int]:
    """Class ids absent from both ground truth and prediction (NaN metrics, excluded from nanmean)."""
    m = validated_matrix(matrix)
    return [i for i in range(m.shape[0]) if m[i, :].sum() == 0 and m[:, i].sum() == 0]


# ----------------------------------------------------------------------------------------------------------
# Split / scene / image accumulation and the counts file (eval/<split>_counts.npz of a run)
# ----------------------------------------------------------------------------------------------------------
class SplitCounts:
    """Counts of one split: the total, one matrix per scene key, and optionally one matrix per image.

    Invariant: the per-scene matrices sum to the total (every image has a scene key; ``""`` when the dataset
    has none, e.g. NPO).

    The ``.npz`` file (``save_npz``/``load_npz``) holds int64 arrays under these keys:
    - ``version``: format version (1); ``num_classes``; ``ignore_index`` (absent when None);
    - ``total``: [C, C];
    - ``scene/<S>``: [C, C] for every scene key S (``scene/`` for the empty key);
    - only when images are kept: ``image_names`` and ``image_scenes`` (unicode [N]) and ``images`` [N, C, C],
      in update order.
    """

    def __init__(
        self,
        num_classes: int = NUM_CLASSES,
        ignore_index: int | None = IGNORE_INDEX,
        keep_images: bool = False,
    ) -> None:
        self.num_classes = num_classes
        self.ignore_index = ignore_index
        self.keep_images = keep_images
        self.total = ConfusionMatrix(num_classes, ignore_index)
        self.scenes: dict[str, ConfusionMatrix] = {}
        self.image_names: list[str] = []
        self.image_scenes: list[str] = []
        self._images: list[np.ndarray] = []

    @property
    def images(self) -> np.ndarray:
        """Per-image matrices, int64 [N, C, C] (N = 0 when images are not kept)."""
        if not self._images:
            return np.zeros((0, self.num_classes, self.num_classes), dtype=np.int64)
        if len(self._images) > 1:
            self._images = [np.concatenate(self._images)]
        return self._images[0]

    def _scene(self, key: str) -> ConfusionMatrix:
        if key not in self.scenes:
            self.scenes[key] = ConfusionMatrix(self.num_classes, self.ignore_index)
        return self.scenes[key]

    def add_images(
        self, matrices: np.ndarray, scenes: Sequence[str] | None = None, names: Sequence[str] | None = None
    ) -> SplitCounts:
        """Add per-image count matrices [B, C, C] with their scene keys and names."""
        per = np.asarray(matrices, dtype=np.int64)
        if per.ndim != 3 or per.shape[1:] != (self.num_classes, self.num_classes):
            raise ValueError(
                f"expected [B, {self.num_classes}, {self.num_classes}] matrices, got {per.shape}"
            )
        b = per.shape[0]
        scenes = [""] * b if scenes is None else [str(s) for s in scenes]
        if len(scenes) != b:
            raise ValueError(f"got {len(scenes)} scene keys for a batch of {b}")
        if self.keep_images:
            if names is None or len(names) != b:
                raise ValueError(f"keep_images needs one name per image ({b}), got {names!r}")
            self.image_names.extend(str(n) for n in names)
            self.image_scenes.extend(scenes)
            self._images.append(per.copy())
        self.total.add_matrix(per.sum(axis=0))
        for key in dict.fromkeys(scenes):
            rows = [i for i, s in enumerate(scenes) if s == key]
            self._scene(key).add_matrix(per[rows].sum(axis=0))
        return self

    def update(
        self,
        pred_batch: Any,
        target_batch: Any,
        scenes: Sequence[str] | None = None,
        names: Sequence[str] | None = None,
    ) -> SplitCounts:
        """Add a batch: ``pred_batch``/``target_batch`` [B, ...] class ids; ``scenes``/``names`` lists of B."""
        return self.add_images(
            batch_confusion(pred_batch, target_batch, self.num_classes, self.ignore_index), scenes, names
        )

    def merge(self, other: SplitCounts) -> SplitCounts:
        """Add another split's counts (e.g. another shard) in place; returns self."""
        if other.num_classes != self.num_classes:
            raise ValueError(
                f"cannot merge {other.num_classes}-class counts into {self.num_classes}-class ones"
            )
        self.total.merge(other.total)
        for key, cm in other.scenes.items():
            self._scene(key).merge(cm)
        if self.keep_images:
            if not other.keep_images:
                raise ValueError("cannot merge counts without per-image matrices into counts that keep them")
            self.image_names.extend(other.image_names)
            self.image_scenes.extend(other.image_scenes)
            self._images.append(other.images.copy())
        return self

    def summary(self, average: str = "nanmean") -> dict[str, Any]:
        """``{"total": metrics, "scenes": {S: metrics}}``, each from ``compute_metrics``."""
        return {
            "total": self.total.compute(average),
            "scenes": {k: cm.compute(average) for k, cm in sorted(self.scenes.items())},
        }

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays written to the counts file (keys in the class docstring)."""
        arrays: dict[str, np.ndarray] = {
            "version": np.array(_COUNTS_VERSION, dtype=np.int64),
            "num_classes": np.array(self.num_classes, dtype=np.int64),
            "total": self.total.matrix,
        }
        if self.ignore_index is not None:
            arrays["ignore_index"] = np.array(self.ignore_index, dtype=np.int64)
        for key, cm in sorted(self.scenes.items()):
            arrays[f"scene/{key}"] = cm.matrix
        if self.keep_images:
            arrays["image_names"] = np.array(self.image_names, dtype=np.str_)
            arrays["image_scenes"] = np.array(self.image_scenes, dtype=np.str_)
            arrays["images"] = self.images
        return arrays

    def save_npz(self, path: str | os.PathLike[str]) -> None:
        """Write the counts file atomically (compressed npz, no pickles)."""
        buf = io.BytesIO()
        np.savez_compressed(buf, **self.to_arrays())
        atomic_write(path, buf.getvalue())

    @classmethod
    def load_npz(cls, path: str | os.PathLike[str]) -> SplitCounts:
        """Read a counts file written by ``save_npz``; a missing or malformed file raises LusegError."""
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise LusegError(f"{path}: cannot read counts file ({e})") from e
        try:
            return cls._from_arrays(arrays)
        except (KeyError, ValueError) as e:
            raise LusegError(f"{path}: malformed counts file ({e})") from e

    @classmethod
    def _from_arrays(cls, arrays: dict[str, np.ndarray]) -> SplitCounts:
        if int(arrays["version"]) != _COUNTS_VERSION:
            raise ValueError(f"unsupported version {int(arrays['version'])}")
        ignore = int(arrays["ignore_index"]) if "ignore_index" in arrays else None
        keep = "images" in arrays
        out = cls(int(arrays["num_classes"]), ignore, keep_images=keep)
        out.total.add_matrix(arrays["total"])
        for key, value in arrays.items():
            if key.startswith("scene/"):
                out._scene(key[len("scene/") :]).add_matrix(value)
        if keep:
            images = arrays["images"].astype(np.int64)
            names, scenes = arrays["image_names"].tolist(), arrays["image_scenes"].tolist()
            if not len(names) == len(scenes) == images.shape[0]:
                raise ValueError("image_names, image_scenes and images differ in length")
            out.image_names, out.image_scenes = list(names), list(scenes)
            out._images = [images] if len(images) else []
        scene_sum = sum((cm.matrix for cm in out.scenes.values()), np.zeros_like(out.total.matrix))
        if out.scenes and not np.array_equal(scene_sum, out.total.matrix):
            raise ValueError("per-scene matrices do not sum to the total")
        return out
