"""Ctrl-C and SIGTERM during training: stop cleanly, never with a half-written checkpoint.

SIGTERM (a scheduler's pre-emption, `kill`) is turned into KeyboardInterrupt for the whole run, so both
end training the same way: the partial epoch is discarded, `last.pt` still holds the end of the last
completed epoch, and `luseg train` exits with code 130 and one line (`TrainingInterrupted`). While an
epoch is being saved, both signals wait until its files are on disk (`deferred_interrupts`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training; the message says what last.pt holds."""


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()  # signal handlers live only there


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt inside the block, as Ctrl-C does."""
    if not _in_main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold SIGINT/SIGTERM until the block ends, then raise KeyboardInterrupt (checkpoints stay whole)."""
    if not _in_main_thread():
        yield
        return
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: caught.append(signum)) for sig in _SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if caught:
        raise KeyboardInterrupt
