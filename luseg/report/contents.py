"""What the report holds: the paper's five tables (and a variants table when a sweep feeds one), their
titles, and the metric columns they show.

The tables follow the LuSeg paper (IROS 2025): I main results, II per scene, III NPO, IV ablation with
runtime, V runtime. Metric keys are those of `luseg.metrics.compute_metrics`.
"""

from __future__ import annotations

TABLES = ("main", "per_scene", "npo", "ablation", "runtime")
# Tables written only when a sweep feeds them (the paper has no such table): fusion variants against LuSeg.
OPTIONAL_TABLES = ("variants",)
TITLES = {
    "main": "Table I — Main results",
    "per_scene": "Table II — Results per scene",
    "npo": "Table III — Results on NPO",
    "ablation": "Table IV — Ablation (modalities, CDFM, contrast source) with runtime",
    "runtime": "Table V — Inference runtime",
    "variants": "Fusion variants against LuSeg",
}
# (metric key, column title) in column order.
METRICS = (
    ("acc_negative", "Acc neg"),
    ("iou_negative", "IoU neg"),
    ("f1_negative", "F1 neg"),
    ("acc_positive", "Acc pos"),
    ("iou_positive", "IoU pos"),
    ("f1_positive", "F1 pos"),
    ("mAcc", "mAcc"),
    ("mIoU", "mIoU"),
    ("mF1", "mF1"),
)
ABLATION_METRICS = (
    ("iou_negative", "IoU neg"),
    ("iou_positive", "IoU pos"),
    ("mAcc", "mAcc"),
    ("mIoU", "mIoU"),
    ("mF1", "mF1"),
)
