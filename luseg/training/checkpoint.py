"""The training checkpoints of a run folder: `last.pt` (to resume) and `best.pt`.

`last.pt` always holds the state at the end of the last completed epoch: the model, optimizer,
scheduler and GradScaler state dicts, every rank's RNG streams, and the loop counters (`TrainState`).
`best.pt` holds the weights of the epoch with the best *validation* mIoU (never the test split).
Both are written atomically by rank 0 and load with `weights_only=True`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from luseg import distributed
from luseg.atomic import atomic_torch_save
from luseg.distributed import Dist
from luseg.runs import Run, load_checkpoint
from luseg.training.reproducibility import rng_state, seed_everything, set_rng_state


class Stateful(Protocol):
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, state: dict[str, Any]) -> Any: ...


@dataclass
class TrainState:
    """The loop's counters; saved in last.pt with the state dicts."""

    run_id: str
    epoch: int = 0  # completed epochs
    iteration: int = 0
    best_mIoU: float | None = None
    best_epoch: int | None = None


_COUNTERS = ("epoch", "iteration", "best_mIoU", "best_epoch")


def save_last(run: Run, d: Dist, parts: Mapping[str, Stateful], state: TrainState) -> None:
    """last.pt: `parts` (model, optimizer, scheduler, scaler) by name, RNG streams, counters."""
    rngs = distributed.all_gather(d, rng_state())  # every rank's streams, so each resumes its own
    if d.main:
        counters = {key: getattr(state, key) for key in _COUNTERS}
        atomic_torch_save(
            {name: part.state_dict() for name, part in parts.items()}
            | {"rng": rngs, **counters, "world_size": d.world, "run_id": state.run_id},
            run.last,
        )


def load_last(run: Run, d: Dist, parts: Mapping[str, Stateful], state: TrainState) -> None:
    """Restore `parts`, the counters and this rank's RNG streams from last.pt."""
    ckpt = load_checkpoint(run.last, map_location=d.device)
    for name, part in parts.items():
        part.load_state_dict(ckpt[name])
    for key in _COUNTERS:
        setattr(state, key, ckpt[key])
    if d.rank < len(ckpt["rng"]) and ckpt["world_size"] == d.world:
        set_rng_state(ckpt["rng"][d.rank])
    else:  # a different world size: fresh per-rank streams (data order is still seeded by epoch)
        seed_everything(1_000_003 * state.epoch + d.rank)


def save_best(run: Run, model: Stateful, state: TrainState, val_miou: float) -> None:
    """best.pt: the weights of the epoch just completed, selected on the validation split."""
    best = {"model": model.state_dict(), "epoch": state.epoch, "val_mIoU": val_miou}
    atomic_torch_save({**best, "selected_on": "validation", "run_id": state.run_id}, run.best)
