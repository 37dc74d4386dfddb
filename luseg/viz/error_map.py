"""How one prediction differs from the ground truth on one frame: the error map and the frame's mIoU.

Error classes (ERROR_CLASSES, drawn with their own AnnotationContext at /error and named in the
sheet's legend): correct black, missed obstacle (false negative: obstacle predicted as background) red,
false alarm (false positive: background predicted as obstacle) yellow, wrong obstacle class
(crater <-> rock) magenta, ignore grey. The names are what a reader sees (viewer hover, legend), so
they say what happened rather than the confusion-matrix cell. The frame's mIoU is the obstacle mIoU of
`luseg.metrics` on that frame alone.
"""

from __future__ import annotations

import numpy as np

from luseg import IGNORE_INDEX, NUM_CLASSES

# Ignore pixels are grey in every map (class maps, error maps, the sheet).
IGNORE_COLOR = (128, 128, 128)
ERROR_CLASSES = (
    (0, "correct", (0, 0, 0)),
    (1, "missed obstacle (FN)", (230, 25, 25)),
    (2, "false alarm (FP)", (255, 225, 25)),
    (3, "wrong obstacle class", (240, 50, 230)),
    (4, "ignore", IGNORE_COLOR),
)
FN, FP, WRONG, IGNORED = 1, 2, 3, 4


def error_map(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """uint8 [H,W] of ERROR_CLASSES ids from class ids `pred` and `gt` (255 = ignore) of the same shape."""
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    gt_obstacle = (gt > 0) & (gt != IGNORE_INDEX)
    out = np.zeros(gt.shape, np.uint8)
    out[gt_obstacle & (pred == 0)] = FN
    out[(gt == 0) & (pred > 0)] = FP
    out[gt_obstacle & (pred > 0) & (pred != gt)] = WRONG
    out[gt == IGNORE_INDEX] = IGNORED
    return out


def frame_miou(pred: np.ndarray, gt: np.ndarray) -> float:
    """The frame's obstacle mIoU (luseg.metrics; NaN when neither obstacle class occurs anywhere).

    Class ids must be 0..NUM_CLASSES-1 in `pred` and additionally 255 (ignore) in `gt`."""
    from luseg.metrics import ConfusionMatrix

    keep = gt != IGNORE_INDEX
    # numpy counts: a 16-frame recording would otherwise spend most of its time in tiny torch calls
    codes = gt[keep].astype(np.int64) * NUM_CLASSES + pred[keep].astype(np.int64)
    matrix = np.bincount(codes, minlength=NUM_CLASSES**2).reshape(NUM_CLASSES, NUM_CLASSES)
    return float(ConfusionMatrix.from_matrix(matrix, IGNORE_INDEX).compute()["mIoU"])
