"""When a run stops: a fixed epoch count, or the plateau rule on validation mIoU.

`train.plateau: {window: K, min_gain: G, min_epochs: M}` makes `train.epochs` a cap: after each epoch
the trainer asks whether the best validation mIoU of the last K epochs beats the best of all the epochs
before them by at least G points (mIoU × 100). When it does not, the curve has flattened and the run
stops (`plateau`); otherwise it trains on, up to the cap (`epoch cap`). No decision is taken before
epoch max(M, K + 1), so that a noisy start cannot end a run. Without `train.plateau` a run trains
exactly `train.epochs` epochs (`fixed epochs`; the paper profile).

The decision reads only the validation mIoU of the epochs recorded in metrics.jsonl, so it is a pure
function of the run's history: a run resumed after any epoch takes the same decision as an
uninterrupted one. Model selection is unchanged (best.pt is the epoch of best validation mIoU), and so
is the learning-rate schedule, which is sized to the cap; the cpu recipes use a per-epoch exponential
decay, which does not depend on the cap at all, so a run that stops on the plateau is the same run
whatever the cap.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

PLATEAU = "plateau"
CAP = "epoch cap"
FIXED = "fixed epochs"


@dataclass(frozen=True)
class PlateauRule:
    """Stop once the last `window` epochs gain less than `min_gain` points of best validation mIoU."""

    window: int = 5
    min_gain: float = 0.5  # points of mIoU (× 100)
    min_epochs: int = 0

    @classmethod
    def from_config(cls, train_cfg: Mapping[str, Any]) -> PlateauRule | None:
        cfg = train_cfg.get("plateau")
        if not cfg:
            return None
        return cls(
            window=int(cfg.get("window", cls.window)),
            min_gain=float(cfg.get("min_gain", cls.min_gain)),
            min_epochs=int(cfg.get("min_epochs") or 0),
        )

    def as_dict(self) -> dict[str, Any]:
        return {"window": self.window, "min_gain": self.min_gain, "min_epochs": self.min_epochs}

    def reached(self, val_miou: Sequence[float]) -> bool:
        """True when the curve `val_miou` (fractions, one per epoch) has flattened."""
        if len(val_miou) < max(self.min_epochs, self.window + 1):
            return False
        gain = plateau_gain(val_miou, self.window)
        return gain is not None and gain < self.min_gain


def _score(value: float) -> float:
    return 100.0 * value if math.isfinite(value) else -100.0  # no obstacle predicted: the worst score


def plateau_gain(val_miou: Sequence[float], window: int) -> float | None:
    """Points gained by the best of the last `window` epochs over the best before them (None if too short)."""
    if len(val_miou) <= window:
        return None
    scores = [_score(float(v)) for v in val_miou]
    return max(scores[-window:]) - max(scores[:-window])


def val_curve(records: Sequence[Mapping[str, Any]]) -> list[float]:
    """Validation mIoU per epoch from metrics.jsonl records."""
    return [float(r["val"]["mIoU"]) for r in records]


def stop_record(train_cfg: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Why the run ended after `records`: the reason, the epochs, the rule and its last gain (timing.json)."""
    rule = PlateauRule.from_config(train_cfg)
    curve = val_curve(records)
    out: dict[str, Any] = {"epochs": len(records), "cap": int(train_cfg["epochs"])}
    if rule is None:
        return {**out, "reason": FIXED}
    gain = plateau_gain(curve, rule.window)
    reason = PLATEAU if rule.reached(curve) else CAP
    return {**out, "reason": reason, "rule": rule.as_dict(), "plateau_gain": gain}
