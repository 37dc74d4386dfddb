"""Running a sweep plan: train the runs, write the bench files, one process per run (docs/architecture.md).

- **Skip, resume, continue.** An item with a finished copy (DONE in its folder, a linked folder, or any
  `<runs-root>/*/<run_id>` trained on the same data folder) is skipped and linked into every folder
  that lists it, so sweeps may run in any order; a started run is resumed by the trainer (from
  checkpoints/last.pt); a failing run is reported and the sweep goes on; runs whose teacher failed are
  skipped; all failures are listed at the end and the exit code is 1.
- **One process per run.** Before it says it trains an item, the sweep takes the item's locks (its run
  folder and its unfinished teacher's: `luseg.runs.run_lock`; a bench file's: `luseg.sweep.locks`).
  An item another process holds (another shard, or the same sweep launched twice) is put off with one
  line naming that PID; the sweep comes back to it at the end, waits until it is free, then finds it
  DONE or resumes it. So two launches of the same sweep do every item once, and N launches leapfrog
  through the plan (`luseg reproduce --jobs`).
- **Manifests.** Each sweep folder gets `sweep-<profile>.json` (`luseg.sweep.manifest`). Run ids hash
  the config, not the data, so a runs folder holds one dataset: a manifest naming another dataset
  (name, layout, generator meta or folder) is refused.
- **Data.** A missing or incomplete dataset folder (a simulation still writing it, or cut short) that a
  run to train needs is an error that says how to make it; no run trains on part of a dataset.
- **Bench items** measure with `luseg.benchmark.bench` into `<runs-root>/<sweep>/bench-<profile>.json`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, TextIO

from luseg.config import EXPERIMENTS
from luseg.errors import LusegError
from luseg.runs import Run, RunBusy, finished_copy
from luseg.sweep.datasets import missing_hint
from luseg.sweep.locks import claim, dataset_lock, holder
from luseg.sweep.manifest import Manifest, manifest_path
from luseg.sweep.plan import BenchJob, Item, Plan, select_shard
from luseg.sweep.schedule import Entry, Progress, Queue, duration

# Measures one bench job and writes its rows (a JSON list) to the given file; raises on failure.
BenchRunner = Callable[[BenchJob, Path], None]


# --- finished copies ---------------------------------------------------------------------------------


def _same_data(path: Path, root: str | None) -> bool:
    """Whether the run at `path` was trained on the data folder `root` (its config.yaml data.root)."""
    try:
        stored = (Run(path).read_config().get("data") or {}).get("root")
    except LusegError:
        return False
    if root is None or stored is None:
        return stored == root
    return Path(stored).resolve() == Path(root).resolve()


def find_done(item: Item, runs_root: Path) -> Path | None:
    """A finished copy of `item`: its own folder, a linked one, or any `<runs-root>/*/<run_id>` on the same data."""
    if item.kind == "bench":
        path = runs_root / item.folder / item.run_id
        return path if path.is_file() else None
    root = ((item.config or {}).get("data") or {}).get("root")
    return finished_copy(runs_root, item.run_id, [item.folder, *item.links], lambda p: _same_data(p, root))


def status(item: Item, runs_root: Path) -> str:
    """done | partial (started, no DONE: the trainer resumes it) | new."""
    if find_done(item, runs_root) is not None:
        return "done"
    home = runs_root / item.folder / item.run_id
    if item.kind == "train" and (Run(home).config.is_file() or Run(home).last.is_file()):
        return "partial"
    return "new"


def _link(target: Path, link: Path) -> None:
    """A relative symbolic link `link` -> `target` (nothing to do when `link` exists)."""
    if link.exists() or link.is_symlink() or target.absolute() == link.absolute():
        return
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(os.path.relpath(target.resolve(), link.parent.resolve()), link, target_is_directory=True)


def _materialise(item: Item, runs_root: Path, folders: Sequence[str]) -> Path | None:
    """Link a finished copy of `item` into each of `folders`; returns the finished copy (or None)."""
    done = find_done(item, runs_root)
    if done is not None and item.kind == "train":
        for folder in folders:
            _link(done, runs_root / folder / item.run_id)
    return done


# --- before the first item ---------------------------------------------------------------------------


def check_data(plan: Plan, todo: Sequence[Item]) -> None:
    """Raise one clear error when a dataset folder that a run to train needs is missing or incomplete
    (a simulation is writing it or was cut short): no run ever trains on part of a dataset."""
    for folder, ds, root, state in plan.missing_data(todo):
        where = f"dataset folder {root} ({ds.get('name')}, sweep {folder})"
        if state == "absent":
            raise LusegError(f"{where} is missing: {missing_hint(ds, plan.profile, root)}")
        pid = holder(partial(dataset_lock, root))
        if pid is not None:
            raise LusegError(
                f"{where} is incomplete: PID {pid or 'unknown'} is simulating it; rerun when it has finished"
            )
        raise LusegError(
            f"{where} is incomplete (a simulation into it was cut short): "
            f"{missing_hint(ds, plan.profile, root)} (it finishes the folder), or `luseg reproduce`"
        )


def write_manifests(plan: Plan, runs_root: Path) -> None:
    """Write `<runs-root>/<sweep>/sweep-<profile>.json`; refuse to mix two datasets in one folder."""
    for folder, manifest in plan.manifests.items():
        path = manifest_path(runs_root, folder, plan.profile)
        if path.is_file() and manifest.dataset is not None:
            old = Manifest.read(path).dataset or {}
            new = manifest.dataset
            if new.get("meta") is None and old.get("root") == new.get("root"):
                new.update(meta=old.get("meta"), meta_file=old.get("meta_file"))  # data folder gone since
            # The generator's meta identifies a simulated dataset wherever it lies; else its folder does.
            same = ("meta",) if old.get("meta") and new.get("meta") else ("root",)
            if any(old.get(k) != new.get(k) for k in ("name", "layout", *same)):
                raise LusegError(
                    f"{path}: these runs were made on {old.get('name')} ({old.get('root')}, meta {old.get('meta')}); "
                    f"now {new.get('name')} ({new.get('root')}, meta {new.get('meta')}). Run ids do not hash the "
                    "data, so use another --runs-root for another dataset"
                )
        manifest.write(path)


# --- bench items -------------------------------------------------------------------------------------


def run_bench_job(
    job: BenchJob, json_path: Path, *, experiments: Path | None = None, out: TextIO | None = None
) -> None:
    """Measure `job` with `luseg.benchmark.bench.run_bench` (this is the one call into the benchmark layer)."""
    from luseg.benchmark.bench import BenchOptions, run_bench

    options = {
        "size": job.size, "batch": job.batch, "runs": job.runs, "warmup": job.warmup,
        "precisions": job.precisions, "device": job.device, "threads": job.threads, "seed": job.seed,
        "recipe": job.recipe, "note": job.note,
    }  # fmt: skip
    opts = BenchOptions(profile=job.profile, **{k: v for k, v in options.items() if v is not None})
    run_bench(
        list(job.models), opts, json_path, partial(print, file=out or sys.stdout, flush=True), experiments
    )


def _run_bench(item: Item, runs_root: Path, bench: BenchRunner, device: str | None) -> None:
    """Write the item's bench file: measured into a temporary name, renamed when complete. The
    caller holds the file's lock (`claim`), so no other process measures into the same name."""
    path = runs_root / item.folder / item.run_id
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.unlink(missing_ok=True)
    job = item.bench
    if device and job.device is None:
        job = replace(job, device=device.split(":")[0])  # luseg bench takes cpu or cuda
    try:
        bench(job, tmp)
        if not tmp.is_file():
            raise LusegError(f"luseg bench of {', '.join(job.models)} wrote no JSON")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


# --- the loop ----------------------------------------------------------------------------------------


@dataclass
class Outcome:
    done: list[str] = field(default_factory=list)
    trained: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    incomplete: list[str] = field(default_factory=list)


def _claim(plan: Plan, item: Item, runs_root: Path) -> contextlib.ExitStack:
    """The locks an item needs before the sweep says it works on it: its bench file, or its run folder
    and the home folder of each teacher not finished yet (the trainer would train it first)."""
    if item.kind == "bench":
        return claim([], bench=runs_root / item.folder / item.run_id)
    teachers = [plan.item(d) for d in item.deps]
    unfinished = [runs_root / t.folder / t.run_id for t in teachers if find_done(t, runs_root) is None]
    return claim([runs_root / item.folder / item.run_id, *unfinished])


@dataclass
class _Loop:
    """Working on one item: skip it (done, or its teacher failed), or train or bench it under its locks."""

    plan: Plan
    runs_root: Path
    run: Callable[[Item], None]  # trains or benches one item
    progress: Progress
    on_item: Callable[[Path | None], None] | None = None  # told the folder it works on (None: none now)
    result: Outcome = field(default_factory=Outcome)
    failed: set[str] = field(default_factory=set)

    def skip_done(self, item: Item, head: str) -> bool:
        """Skip `item` when a finished copy exists (linked into its folders)."""
        if _materialise(item, self.runs_root, [item.folder, *item.links]) is None:
            return False
        self.progress.left.discard(item.run_id)
        self.result.done.append(item.name)
        self.progress.say(f"{head}: done, skipped")
        return True

    def skip_orphan(self, item: Item, head: str) -> bool:
        """Skip `item` (as failed) when one of its teachers failed: it cannot train without it."""
        bad = [d for d in item.deps if d in self.failed]
        if not bad:
            return False
        self.progress.left.discard(item.run_id)
        self.failed.add(item.run_id)
        self.result.failed.append((item.name, f"skipped: its teacher {bad[0]} failed"))
        self.progress.say(f"{head}: skipped (teacher {bad[0]} failed)")
        return True

    def attempt(self, entry: Entry) -> RunBusy | None:
        """Skip, train or bench one item; a RunBusy when another process holds it (nothing said yet)."""
        item, head = entry.item, self.progress.head(entry)
        if self.skip_done(item, head) or self.skip_orphan(item, head):
            return None
        try:
            locks = _claim(self.plan, item, self.runs_root)
        except RunBusy as err:
            return err
        with locks:
            if self.skip_done(item, head):  # finished by another process since the first look
                return None
            with self._telling(self.runs_root / item.folder / item.run_id):
                return self.work(item, head)

    @contextlib.contextmanager
    def _telling(self, folder: Path) -> Iterator[None]:
        """Tell `on_item` the folder worked on in the block, and None after it."""
        if self.on_item is not None:
            self.on_item(folder)
        try:
            yield
        finally:
            if self.on_item is not None:
                self.on_item(None)

    def work(self, item: Item, head: str) -> RunBusy | None:
        """Train or bench `item`; a RunBusy when a folder it needs turns out to be held (tried again later)."""
        state = status(item, self.runs_root)
        what = "benchmarking" if item.kind == "bench" else {"partial": "resuming"}.get(state, "training")
        self.progress.starting(item, head, what)
        t0 = time.perf_counter()
        try:
            self.run(item)
        except KeyboardInterrupt:
            self.progress.say(f"{head}: interrupted")
            raise
        except RunBusy as err:  # a folder the claim could not foresee: let the loop come back to it
            self.progress.left.add(item.run_id)
            return err
        except Exception as err:  # one run's failure must not stop the sweep
            self._failed(item, head, err)
            self.progress.spent.append(time.perf_counter() - t0)
            return None
        self.progress.spent.append(time.perf_counter() - t0)
        self._finished(item, head)
        return None

    def _failed(self, item: Item, head: str, err: Exception) -> None:
        """Record and say a run's failure; called while `err` is handled, so its traceback prints."""
        self.failed.add(item.run_id)
        message = f"{type(err).__name__}: {err}" if not isinstance(err, LusegError) else str(err)
        self.result.failed.append((item.name, message))
        traceback.print_exc(file=sys.stderr)
        self.progress.say(f"{head}: FAILED ({message.splitlines()[0] if message else type(err).__name__})")

    def _finished(self, item: Item, head: str) -> None:
        """After a run returned: done (linked into its folders), or stopped before DONE."""
        if _materialise(item, self.runs_root, [item.folder, *item.links]) is None:
            self.result.incomplete.append(item.name)
            self.progress.say(f"{head}: stopped before DONE (rerun to continue)")
        else:
            self.result.trained.append(item.name)
            self.progress.say(f"{head}: done in {duration(self.progress.spent[-1])}")


def _drain(loop: _Loop, queue: Queue) -> None:
    """Try the queue's items until none is left, putting off (in one line each) those it cannot do now."""
    say, head = loop.progress.say, loop.progress.head
    while queue:
        entry = queue.next(loop.progress)
        if queue.put_off_bench(entry):
            say(
                f"{head(entry)}: put off until the runs other processes hold are finished (timings need a quiet machine)"
            )
            continue
        err = loop.attempt(entry)
        if err is not None:  # another shard (or a second launch of this one) is on it
            queue.busy.append((entry, err))
            say(f"{head(entry)}: skipped: in use by PID {err.pid or 'unknown'}; coming back to it")


def execute(
    plan: Plan,
    runs_root: str | Path,
    *,
    shard: tuple[int, int] = (0, 1),
    device: str | None = None,
    experiments: Path = EXPERIMENTS,
    bench: BenchRunner | None = None,
    out: TextIO | None = None,
    skip_bench: bool = False,
    on_item: Callable[[Path | None], None] | None = None,
    only: Collection[str] | None = None,
    workers: int = 1,
) -> Outcome:
    """Run the shard's items in plan order (module docstring). Returns what happened to each.
    `on_item(folder)` is called when work on an item starts, `on_item(None)` when it ends. `only`: just
    the items with these run ids, without their teachers (a Slurm job: the scheduler ran those first).
    `workers`: processes sharing the plan (`luseg.sweep.parallel`), for the ETA."""
    out = out or sys.stdout
    runs_root = Path(runs_root)
    bench = bench or partial(run_bench_job, experiments=experiments, out=out)
    selection = [(i, o) for i, o in select_shard(plan, *shard) if not (skip_bench and i.kind == "bench")]
    if only is not None:
        selection = [(i, True) for i in plan.items if i.run_id in only]
    todo = [item for item, _ in selection if status(item, runs_root) != "done"]
    check_data(plan, todo)
    write_manifests(plan, runs_root)
    run = partial(_run_item, plan, runs_root, bench=bench, device=device, experiments=experiments)
    say = partial(print, file=out, flush=True)
    progress = Progress(
        say, len(selection), {item.run_id for item in todo}, workers=workers,
        unfinished=lambda: sum(status(item, runs_root) != "done" for item in todo),
    )  # fmt: skip
    loop = _Loop(plan, runs_root, run, progress, on_item)
    _drain(loop, Queue([Entry(k, item, owned) for k, (item, owned) in enumerate(selection, 1)]))
    return loop.result


def _run_item(
    plan: Plan, runs_root: Path, item: Item, *, bench: BenchRunner, device: str | None, experiments: Path
) -> None:
    """Train `item` (its teachers linked beside it first) or measure its bench file."""
    from luseg.training.trainer import train

    if item.kind == "bench":
        _run_bench(item, runs_root, bench, device)
        return
    for dep in item.deps:  # the teacher must sit beside its Stage II run (luseg.training.teacher)
        _materialise(plan.item(dep), runs_root, [item.folder])
    train(
        item.config, runs_root / item.folder / item.run_id, device=device, experiments=experiments,
        teacher_overrides=item.teacher_overrides,
    )  # fmt: skip


def summary(result: Outcome, out: TextIO) -> int:
    """Print what happened; returns the exit code (1 when any run failed)."""
    print(
        f"sweep: {len(result.trained)} run now, {len(result.done)} already done, "
        f"{len(result.incomplete)} incomplete, {len(result.failed)} failed",
        file=out,
    )
    for name in result.incomplete:
        print(f"  incomplete: {name} (rerun the same command to continue)", file=out)
    if result.failed:
        print(f"{len(result.failed)} run(s) failed:", file=out)
        for name, message in result.failed:
            print(f"  {name}: {message.splitlines()[0] if message else ''}", file=out)
        return 1
    return 0


def run_plan(plan: Plan, *, runs_root: str | Path, out: TextIO | None = None, **options: Any) -> int:
    """`luseg sweep` without the printing options: the plan's notes, its items, the summary; the exit code.
    `options` are `execute`'s (shard, device, experiments, bench, skip_bench, on_item, workers)."""
    out = out or sys.stdout
    for note in plan.notes:
        print(note, file=out)
    result = execute(plan, runs_root, out=out, **options)
    return summary(result, out)
