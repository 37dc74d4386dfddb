"""The order in which a sweep works through its items, and the lines it prints about them (`execute`).

`Queue` holds the rule for coming back to an item: one that another process holds is tried again at
the end, after waiting for its holder; a bench item waits while such a run is put off. `Progress`
words the `[k/N] name (label, seed s)` lines, with the elapsed time and the ETA.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

from luseg.runs import RunBusy
from luseg.sweep.locks import wait_for
from luseg.sweep.plan import Item


def duration(seconds: float) -> str:
    """`4m05s`, `1h02m03s`: the elapsed, ETA and run times of the progress lines."""
    seconds = round(seconds)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


class Entry(NamedTuple):
    """One item of the shard: its number in the `[k/N]` lines, the item, and whether the shard owns it
    (False: another shard's teacher, trained here first because an item of this shard needs it)."""

    k: int
    item: Item
    owned: bool


@dataclass
class Progress:
    """The printed lines: each starts with the item's `[k/N] name (label, seed s)` head; the line that
    starts work on an item adds the elapsed time and the ETA: the mean time of the items worked on so
    far, times the items not yet finished, over the `workers` sharing the plan. `unfinished` counts
    them on disk, so items other workers finished are not counted again (without it: the items this
    process has not started)."""

    say: Callable[[str], None]
    total: int
    left: set[str]  # run ids still to train or bench
    spent: list[float] = field(default_factory=list)  # seconds of each item worked on
    start: float = field(default_factory=time.perf_counter)
    workers: int = 1  # processes working through the same plan (`luseg reproduce --jobs`)
    unfinished: Callable[[], int] | None = None  # items without a finished copy, the one starting included

    def head(self, entry: Entry) -> str:
        item = entry.item
        seed = "" if item.seed is None else f", seed {item.seed}"
        mine = "" if entry.owned else " [dependency of this shard]"
        return f"[{entry.k}/{self.total}] {item.name} ({item.label}{seed}){mine}"

    def starting(self, item: Item, head: str, what: str) -> None:
        """Say that work (`what`: training, resuming, benchmarking) on `item` starts; it is no longer left."""
        eta = "n/a"
        if self.spent:  # the folders are read only once there is a mean to multiply
            left = self.unfinished() if self.unfinished is not None else len(self.left)
            eta = duration(sum(self.spent) / len(self.spent) * left / max(1, self.workers))
        self.left.discard(item.run_id)
        self.say(f"{head}: {what} (elapsed {duration(time.perf_counter() - self.start)}, ETA {eta})")


@dataclass
class Queue:
    """The shard's items in plan order, and the rule for coming back to one. An item that another
    process holds is put off (`busy`); once nothing else is left, the sweep waits for the first one's
    holder, then tries it again. A bench item is put off (`later`) while a run that another process holds
    is: timings need a quiet machine."""

    todo: list[Entry]
    busy: list[tuple[Entry, RunBusy]] = field(default_factory=list)
    later: list[Entry] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.todo or self.busy or self.later)

    def next(self, progress: Progress) -> Entry:
        """The next item to try; when only put-off items are left, the first held one after waiting
        for its holder (said in one line), else the first bench item."""
        if not self.todo and self.busy:
            entry, err = self.busy.pop(0)
            progress.say(f"{progress.head(entry)}: waiting for PID {err.pid or 'unknown'} ({err.label})")
            wait_for(err)
            self.todo.append(entry)
        elif not self.todo:
            self.todo.append(self.later.pop(0))
        return self.todo.pop(0)

    def put_off_bench(self, entry: Entry) -> bool:
        """Put `entry` off when it is a bench item and a run that another process holds is put off."""
        if entry.item.kind == "bench" and any(e.item.kind == "train" for e, _ in self.busy):
            self.later.append(entry)
            return True
        return False
