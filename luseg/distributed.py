"""Single-node and multi-node data parallelism through torchrun.

`torchrun --standalone --nproc-per-node N -m luseg.cli train …` sets RANK / LOCAL_RANK / WORLD_SIZE; then
`setup()` joins the process group (NCCL on CUDA, gloo on CPU). Without RANK everything here is a no-op
for one process, so the trainer has one code path. Training uses torch's DistributedSampler (seeded,
`set_epoch`, drop_last); evaluation shards `indices[rank::world]` with no padding, so every sample is
counted exactly once, and the per-rank confusion matrices are summed / gathered.
"""

from __future__ import annotations

import contextlib
import datetime
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from luseg.errors import LusegError
from luseg.metrics import SplitCounts
from luseg.runs import Run


@dataclass(frozen=True)
class Dist:
    """This process's place in the job: rank, world size, local rank and device."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    owner: bool = False  # this code joined the process group, so it also leaves it

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world > 1 or (dist.is_available() and dist.is_initialized())


def pick_device(requested: str | None = None, local_rank: int = 0) -> torch.device:
    """`requested` ("cpu", "cuda", "cuda:1") or, by default, this rank's GPU when there is one."""
    from luseg.config_schema import check_device

    check_device(requested)  # one line for `cuda` on a CPU-only torch, `tpu`, a missing GPU index
    if requested and requested != "auto":
        return torch.device(requested)
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device("cpu")


def setup(device: str | None = None, timeout_s: float = 1800.0) -> Dist:
    """Join the torchrun process group when RANK is set (or one is already initialised), else one process."""
    if dist.is_available() and dist.is_initialized():  # e.g. a test that spawned the ranks itself
        rank, world = dist.get_rank(), dist.get_world_size()
        local = int(os.environ.get("LOCAL_RANK", rank))
        return Dist(rank, world, local, pick_device(device, local))
    if "RANK" not in os.environ:
        return Dist(device=pick_device(device))
    local = int(os.environ.get("LOCAL_RANK", 0))
    dev = pick_device(device, local)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
    return Dist(dist.get_rank(), dist.get_world_size(), local, dev, owner=True)


def teardown(d: Dist) -> None:
    if d.owner and dist.is_initialized():
        dist.destroy_process_group()


def barrier(d: Dist) -> None:
    if d.enabled:
        dist.barrier()


def broadcast_object(d: Dist, obj: Any) -> Any:
    """Rank 0's `obj` on every rank (e.g. an error message or a decision only rank 0 can make)."""
    if not d.enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


@contextlib.contextmanager
def own_run(d: Dist, run: Run) -> Iterator[None]:
    """Rank 0 holds the run folder's lock (luseg.runs.run_lock) for the block. If another process
    holds it, every rank raises the one-line error (RunBusy on rank 0) before anything is written."""
    with contextlib.ExitStack() as stack:
        error: LusegError | None = None
        if d.main:
            try:
                stack.enter_context(run.lock())
            except LusegError as err:
                error = err
        message = broadcast_object(d, None if error is None else str(error))
        if error is not None:
            raise error
        if message is not None:
            raise LusegError(message)
        yield


def all_gather(d: Dist, obj: Any) -> list[Any]:
    """Every rank's `obj`, in rank order (a one-element list for one process)."""
    if not d.enabled:
        return [obj]
    parts: list[Any] = [None] * d.world
    dist.all_gather_object(parts, obj)
    return parts


def all_mean(d: Dist, values: dict[str, float]) -> dict[str, float]:
    """Mean of scalar values over ranks (for logging the loss of the whole batch)."""
    if not d.enabled or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=_comm_device(d))
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return {k: float(v) / d.world for k, v in zip(keys, t.tolist())}


def _comm_device(d: Dist) -> torch.device:
    return d.device if dist.get_backend() == "nccl" else torch.device("cpu")


def sync_buffers(d: Dist, model: torch.nn.Module) -> None:
    """Copy rank 0's buffers (BN running statistics) to every rank.

    DDP broadcasts buffers at the start of each forward, so after the last training step every rank
    holds its own statistics; validation must use the weights that rank 0 saves.
    """
    if not d.enabled:
        return
    with torch.no_grad():
        for buf in model.buffers():
            dist.broadcast(buf.data, src=0)


def eval_indices(length: int, d: Dist) -> list[int]:
    """This rank's evaluation samples: `indices[rank::world]`, no padding, no duplicates."""
    return list(range(length))[d.rank :: d.world]


def reduce_counts(d: Dist, counts: SplitCounts, indices: list[int]) -> SplitCounts:
    """Sum the ranks' split counts on every rank; per-image matrices come back in dataset order.

    The split total is all-reduced (a SUM of int64 counts is exact); scenes and images are gathered,
    because a rank may not see every scene. The re-assembled per-scene matrices must sum to the total.
    """
    if not d.enabled:
        return counts
    total = torch.from_numpy(counts.total.matrix).to(_comm_device(d))
    dist.all_reduce(total, op=dist.ReduceOp.SUM)
    local = {
        "indices": list(indices),
        "images": counts.images,
        "names": counts.image_names,
        "scenes": counts.image_scenes,
        "scene_matrices": {k: cm.matrix for k, cm in counts.scenes.items()},
    }
    parts = all_gather(d, local)
    out = SplitCounts(counts.num_classes, counts.ignore_index, keep_images=counts.keep_images)
    if counts.keep_images:
        rows = sorted((i, p, j) for p, part in enumerate(parts) for j, i in enumerate(part["indices"]))
        for _, p, j in rows:
            part = parts[p]
            out.add_images(part["images"][j : j + 1], [part["scenes"][j]], [part["names"][j]])
    else:
        for part in parts:  # each scene matrix enters as one pseudo-image of that scene
            for key, m in part["scene_matrices"].items():
                out.add_images(np.asarray(m)[None], [key])
    if not np.array_equal(out.total.matrix, total.cpu().numpy()):
        raise RuntimeError("gathered per-scene counts do not sum to the all-reduced total")
    return out
