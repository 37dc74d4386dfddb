"""One simulation job = one terrain and the rover trajectory over it: build, render every frame, write it.

Jobs are independent and seeded only by (run seed, terrain index[, frame index]), so a pool can run them in any
order on any number of workers and produce byte-identical files.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from data_tools.sim import labels, landscape, photometry, writer
from data_tools.sim.camera import Intrinsics
from data_tools.sim.render import render
from data_tools.sim.trajectory import rover_poses

DATASET = "LunarSeg-sim"


@dataclass(frozen=True)
class TerrainJob:
    index: int  # global terrain index (names, seeds)
    family: str
    names: tuple[str, ...]  # one per frame, in capture order
    seed: int
    params: dict  # the family's resolved parameters (command-line size and clearance already applied)


@dataclass
class Frame:
    name: str
    rgb: np.ndarray  # uint8 (H, W, 3)
    depth_mm: np.ndarray  # uint16 (H, W), planar depth in mm, 0 = sky
    label: np.ndarray  # uint8 (H, W) in {0, 1, 2}
    meta: dict
    depth_m: np.ndarray | None = None  # float32 planar depth (kept in memory only)


def frame_name(family: str, terrain: int, frame: int) -> str:
    """Sorts in capture order within a family and names its terrain/trajectory: e.g. LR_t0003_f0012."""
    return f"{family}_t{terrain:04d}_f{frame:04d}"


def intrinsics(params: dict) -> Intrinsics:
    cam = params["camera"]
    return Intrinsics.from_fov(int(cam["width"]), int(cam["height"]), float(cam["hfov_deg"]))


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """uint16 millimetres, 0 = no surface; hits closer than 0.5 mm stay 1, far ones clamp at 65535."""
    mm = np.rint(depth_m * 1000.0)
    mm = np.where(depth_m > 0, np.clip(mm, 1, 65535), 0)
    return mm.astype(np.uint16)


class _Clock:
    """Accumulates CPU seconds (and wall seconds, if a second dict is given) per stage; no-op without dicts."""

    def __init__(self, cpu: dict | None, wall: dict | None = None) -> None:
        self.cpu, self.wall = cpu, wall
        self.t, self.w = time.process_time(), time.perf_counter()

    def __call__(self, stage: str) -> None:
        if self.cpu is not None:
            now = time.process_time()
            self.cpu[stage] = self.cpu.get(stage, 0.0) + now - self.t
            self.t = now
        if self.wall is not None:
            now = time.perf_counter()
            self.wall[stage] = self.wall.get(stage, 0.0) + now - self.w
            self.w = now


def terrain_frames(
    job: TerrainJob, keep_depth: bool = False, timings: dict | None = None, wall: dict | None = None
) -> Iterator[Frame]:
    """Render every frame of one job (nothing written). `timings` / `wall` collect CPU / wall seconds per
    stage; stage "terrain" is the per-terrain set-up (build, sun, trajectory, sensor pattern)."""
    cv2.setNumThreads(1)  # determinism and no oversubscription under a process pool
    clock = _Clock(timings, wall)
    p = job.params
    terrain, path, info = landscape.build(p, job.seed, job.index, len(job.names))
    intr = intrinsics(p)
    sensor = p["sensor"]
    rng_s = landscape.rng_for(job.seed, job.index, "sensor")
    poses = rover_poses(terrain, path, p["camera"], p["trajectory"], rng_s)
    wb = np.asarray(sensor["white_balance"], np.float64)
    wb = wb * (1.0 + float(sensor["white_balance_jitter"]) * rng_s.uniform(-1, 1, 3))
    pattern = photometry.SensorPattern.draw(intr, sensor, rng_s, wb)
    cam_h = float(p["camera"]["height_m"])
    for k, (name, pose) in enumerate(zip(job.names, poses)):
        rng_f = landscape.rng_for(job.seed, job.index, "sensor", frame=k)
        clock("terrain")
        geom = render(terrain, intr, pose, p["render"], cam_height=cam_h)
        clock("render")
        sh = photometry.shade(geom, terrain, intr.fx, p["photometry"])
        clock("shade")
        rgb, gain = photometry.image(geom, sh, intr, sensor, pattern, rng_f)
        clock("image")
        label, rock, crater = labels.label_frame(geom, terrain)
        cls = label.reshape(-1)[geom.index]
        clock("labels")
        counts = np.bincount(label.reshape(-1), minlength=3)[:3]
        meta = {
            "name": name,
            "scene": job.family,
            "dataset": DATASET,
            "terrain_index": job.index,
            "frame_index": k,
            "time_s": round(float(path["t"][k]), 4),
            "seeds": {"run": job.seed, "terrain": job.index, "frame": k},
            "intrinsics": {
                "width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy,
                "cx": intr.cx, "cy": intr.cy, "K": intr.matrix().tolist(),
            },
            "pose": {
                **pose.as_dict(),
                "rover_xy_m": [round(float(path["x"][k]), 6), round(float(path["y"][k]), 6)],
                "camera_height_m": cam_h,
                "camera_forward_m": float(p["camera"]["forward_m"]),
            },
            "sun": {
                "azimuth_deg": info["sun_azimuth_deg"],
                "elevation_deg": info["sun_elevation_deg"],
                "azimuth_from_heading_deg": round(
                    (info["sun_azimuth_deg"] - float(np.degrees(pose.yaw))) % 360.0, 4
                ),
            },
            "labels": labels.rule_record(p, counts),
            "depth": {"unit": "mm", "type": "planar", "sky": 0, "clamp": 65535},
            "photometry": {"model": p["photometry"]["model"], "exposure_gain": round(gain, 6)},
            "terrain": info,
            "instances": labels.visible_instances(terrain, cls, rock, crater),
        }  # fmt: skip
        clock("meta")
        yield Frame(name, rgb, depth_to_mm(geom.depth), label, meta, geom.depth if keep_depth else None)
        clock("write")  # time spent by the consumer (PNG encoding, files) until the next frame is asked for


def run_job(job: TerrainJob, out: str, tick: Callable[[int], None] | None = None) -> dict:
    """Render and write one job's frames; returns per-frame class pixel counts, CPU and wall seconds per stage."""
    root = Path(out)
    t0 = time.perf_counter()
    counts = {}
    timings: dict[str, float] = {}
    wall: dict[str, float] = {}
    for frame in terrain_frames(job, timings=timings, wall=wall):
        writer.write_frame(root, frame.name, frame.rgb, frame.depth_mm, frame.label, frame.meta)
        counts[frame.name] = frame.meta["labels"]["class_pixels"]
        if tick is not None:
            tick(1)
    return {
        "index": job.index,
        "family": job.family,
        "counts": counts,
        "seconds": time.perf_counter() - t0,
        "cpu": timings,
        "wall": wall,
    }


def finished_job(job: TerrainJob, out: str | Path) -> dict | None:
    """`run_job`'s result for a job whose every frame an earlier, cut-short run already wrote (files are
    whole or absent: writer.atomic_write), with its class pixel counts read back; None if any is missing."""
    root, counts = Path(out), {}
    for name in job.names:
        if not all((root / rel).is_file() for rel in writer.frame_files([name])):
            return None
        try:
            counts[name] = json.loads((root / "meta" / f"{name}.json").read_text())["labels"]["class_pixels"]
        except (OSError, ValueError, KeyError, TypeError):
            return None
    return {"index": job.index, "family": job.family, "counts": counts, "seconds": 0.0, "cpu": {}, "wall": {}}
