"""`luseg simulate`: the command around `data_tools.sim.simulate.simulate`, holding the dataset folder's lock.

The lock lives in the experiment layer (`luseg.sweep.locks`), above the simulator, so the command passes
it in; `luseg reproduce` does the same (`luseg.sweep.datasets.generate`).
"""

from __future__ import annotations

import argparse

from data_tools.sim.simulate import simulate
from luseg.sweep.locks import dataset_lock


def _handler(args: argparse.Namespace) -> int:
    summary = simulate(
        args.out,
        frames=args.frames,
        scene_list=args.scenes,
        size=args.size,
        seed=args.seed,
        workers=args.workers,
        split=args.split,
        clearance=args.clearance_m,
        config=args.config,
        frames_per_terrain=args.frames_per_terrain,
        extra_test_terrains=args.extra_test_terrains,
        overwrite=args.overwrite,
        progress=not args.quiet,
        lock=dataset_lock,
    )
    fps = summary["frames"] / max(summary["seconds"], 1e-9)
    print(
        f"wrote {summary['frames']} frames ({summary['terrains']} terrains) to {args.out} in "
        f"{summary['seconds']:.1f} s ({fps:.1f} frames/s, {summary['workers']} workers); "
        f"splits {summary['split_frames']}"
    )
    for fam, r in summary["class_pixel_fraction"].items():
        print(
            f"  {fam}: background {100 * r[0]:.2f} %  negative {100 * r[1]:.2f} %  positive {100 * r[2]:.2f} %"
        )
    return 0


def register(commands) -> None:
    from luseg.data.size import SIZE_HELP

    p = commands.add(
        "simulate", _handler, "generate a LunarSeg-sim RGB-D dataset (procedural lunar simulator)"
    )
    p.add_argument("--out", required=True, help="output folder (LunarSeg layout)")
    p.add_argument("--frames", type=int, default=5143, help="number of frames (default: the paper's 5143)")
    p.add_argument("--scenes", default=None, help="scene families, comma-separated (default HF,HR,LF,LR)")
    p.add_argument("--size", default=None,
                   help=f"image size, {SIZE_HELP} (default 480x640, 90 deg horizontal FOV)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--split", choices=("terrain", "random"), default="terrain",
                   help="terrain-disjoint splits (default) or the paper's frame-level random split")  # fmt: skip
    p.add_argument("--clearance-m", type=float, default=None, help="obstacle height/depth threshold (0.10)")
    p.add_argument("--config", default=None, help="scene-preset YAML merged over data_tools/scenes.yaml")
    p.add_argument("--frames-per-terrain", type=int, default=None, help="trajectory length in frames (64)")
    p.add_argument("--extra-test-terrains", type=int, default=0,
                   help="whole test terrains added after the proportional split; train and validation "
                   "stay as without them (default 0)")  # fmt: skip
    p.add_argument("--overwrite", action="store_true",
                   help="replace the dataset an earlier `luseg simulate` wrote in --out (only the files it wrote)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
