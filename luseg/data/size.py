"""Image sizes: the one convention of every `--size` flag (simulate, bench, bench-train, reports).

A size is written HEIGHTxWIDTH, like `data.size: [H, W]` in the configs and torch's [.., H, W] tensors:
`480x640` is the paper's 640-wide, 480-high frame. `×` is accepted for `x`.
"""

from __future__ import annotations

from typing import Any

from luseg.errors import LusegError

SIZE_HELP = "HEIGHTxWIDTH in pixels, e.g. 480x640 (every --size flag of luseg reads height first)"


def parse_size(text: str, multiple: int = 1, flag: str = "--size") -> tuple[int, int]:
    """'480x640' -> (480, 640). Both sides must be positive multiples of `multiple` (a network's stride)."""
    try:
        h, w = (int(p) for p in str(text).lower().replace("×", "x").split("x"))
    except ValueError:
        raise LusegError(f"{flag} {text!r}: expected HEIGHTxWIDTH, e.g. 480x640") from None
    if h <= 0 or w <= 0 or h % multiple or w % multiple:
        need = f"positive multiples of {multiple}" if multiple > 1 else "positive"
        raise LusegError(f"{flag} {text}: height and width must be {need}, e.g. 480x640")
    return h, w


def size_text(size: Any) -> str:
    """[480, 640] -> '480x640' (the inverse of `parse_size`)."""
    h, w = size
    return f"{int(h)}x{int(w)}"
