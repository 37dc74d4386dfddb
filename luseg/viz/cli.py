"""`luseg view`: every model of a run or sweep side by side in one rerun recording.

`view()` runs the viewer layer top to bottom — select the runs (selection), load the frames and
predict (frames), then log them (rerun_log) and/or draw the overlay sheet (sheet) — and `register`
adds the command line.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from luseg.errors import LusegError
from luseg.viz.frames import (
    check_same_data,
    data_config,
    display_size,
    frame_indices,
    load_frames,
    predict,
    predictions_at,
)
from luseg.viz.rerun_log import log_all, open_recording, recording_id, write_recording
from luseg.viz.selection import find_runs, models_from_runs, select_runs
from luseg.viz.sheet import write_sheet

if TYPE_CHECKING:
    from luseg.cli import Commands

DEFAULT_FRAMES = 16


def view(
    target: str | Path,
    out: str | Path | None = None,
    *,
    frames: int = DEFAULT_FRAMES,
    split: str = "test",
    checkpoint: str = "best",
    data_root: str | None = None,
    device: str | None = None,
    sheet: str | Path | None = None,
    spawn: bool = True,
) -> dict[str, Any]:
    """Predict with every model of `target` on `frames` frames of `split`, then write `out` (.rrd),
    spawn the viewer (no `out`, `spawn`), and/or write the overlay `sheet` (.png)."""
    from luseg.data import build_dataset
    from luseg.distributed import pick_device

    if out is not None and Path(out).suffix != ".rrd":
        raise LusegError(f"{out}: the recording must be a .rrd file")
    if sheet is not None and Path(sheet).suffix.lower() != ".png":
        raise LusegError(f"{sheet}: the sheet must be a .png file")
    if out is None and spawn and sheet is None:
        check_viewer()
    selected = select_runs(find_runs(target))
    cfgs = [run.read_config() for _, run in selected]
    datasets = [build_dataset(data_config(c, data_root), split, train=False) for c in cfgs]
    check_same_data(selected, datasets)
    indices = frame_indices(len(datasets[0]), frames)
    shown = build_dataset({**data_config(cfgs[0], data_root), "size": display_size(cfgs)}, split, train=False)
    frame_list = load_frames(shown, indices)
    models = models_from_runs(selected)
    dev = pick_device(device)
    preds = {}
    for m, (_, run), ds in zip(models, selected, datasets):
        raw = predict(run, ds, indices, checkpoint=checkpoint, device=dev, label=m.label)
        preds[m.key] = predictions_at(raw, frame_list)
    curves = {m.key: run.read_metrics() for m, (_, run) in zip(models, selected)}
    rec_id = recording_id([*(str(r.path.resolve()) for _, r in selected), split, checkpoint, str(indices)])
    result: dict[str, Any] = {
        "models": [m.label for m in models],
        "frames": len(indices),
        "recording_id": rec_id,
    }
    if out is not None:
        result["out"] = write_recording(out, models, frame_list, preds, curves, rec_id=rec_id, progress=True)
    elif spawn and sheet is None:
        with open_recording(None, models, rec_id, spawn=True) as rec:
            log_all(rec, models, frame_list, preds, curves, progress=True)
    if sheet is not None:
        result["sheet"] = write_sheet(sheet, frame_list, models, preds)
    return result


def check_viewer() -> None:
    """Refuse, before any prediction, to stream to a viewer that cannot open: `rerun` is not on PATH
    (rerun's spawn looks for it there), or a Linux machine has no display to show its window on."""
    if shutil.which("rerun") is None:
        why = "no rerun viewer on PATH (pip install rerun-sdk puts one there)"
    elif sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        why = "no display on this machine (DISPLAY and WAYLAND_DISPLAY are unset)"
    else:
        return
    raise LusegError(
        f"luseg view: cannot open a viewer: {why}; write a recording with --out FILE.rrd and open it "
        "with `rerun FILE.rrd` where a viewer runs"
    )


# --- command line ----------------------------------------------------------------------------------


def _cmd_view(args: argparse.Namespace) -> int:
    result = view(
        args.target, args.out, frames=args.frames, split=args.split, checkpoint=args.checkpoint,
        data_root=args.data, device=args.device, sheet=args.sheet,
    )  # fmt: skip
    print(f"models: {', '.join(result['models'])} ({result['frames']} frames of {args.split})")
    for key in ("out", "sheet"):
        if key in result:
            size = Path(result[key]).stat().st_size
            print(f"wrote {result[key]} ({size / 1e6:.2f} MB)")
    if "out" in result:
        print(f"open it with: rerun {result['out']}")
    return 0


def register(commands: Commands) -> None:
    """Add `luseg view` to the `luseg` command table (luseg.cli.Commands)."""
    p = commands.add(
        "view",
        _cmd_view,
        "show every model of a run or sweep side by side in rerun (spawns the viewer, or --out FILE.rrd)",
    )
    p.add_argument(
        "target", type=Path, metavar="RUN_OR_SWEEP", help="a run folder, a sweep folder or a runs root"
    )
    p.add_argument("--out", type=Path, default=None, help="write this .rrd instead of spawning the viewer")
    p.add_argument(
        "--frames", type=int, default=DEFAULT_FRAMES, help=f"frames to log (default {DEFAULT_FRAMES})"
    )
    p.add_argument("--split", default="test", help="split file stem (default: test)")
    p.add_argument("--checkpoint", choices=("best", "last"), default="best")
    p.add_argument("--data", default=None, help="dataset root, if it moved since training")
    p.add_argument("--device", default=None, help="cpu, cuda (default: a GPU if there is one)")
    p.add_argument(
        "--sheet", type=Path, default=None, help="also write an overlay sheet PNG (for the README)"
    )
