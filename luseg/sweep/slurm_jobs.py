"""Which Slurm jobs a sweep submits, and what each one waits for (`luseg sweep --launcher slurm`).

One job per item, packed into job arrays: `stage 1` holds every run without a teacher to wait for
(the Stage I teachers, and the models that need none); each Stage II run waits for its own teacher
(`afterok`), so the Stage II runs are one array per teacher, and a failed teacher stops only the runs
that need it. The bench item waits for every training job to end (`afterany`: timings want a quiet
machine, not trained weights), and the extra jobs (`luseg reproduce`'s report) wait for everything.

The plan's items are split three ways before this: done (nothing to submit), live (a job of an earlier
submission is queued or running: depended on by its job id, never submitted twice) and to do. This
module is pure: it names items by run id and existing jobs by id; `luseg.sweep.slurm` submits.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field

from luseg.sweep.plan import Item, Plan


@dataclass(frozen=True)
class Target:
    """What a job waits for: an item submitted in this round (its job id is known once its array is
    submitted) or an existing job of an earlier round."""

    run_id: str | None = None
    job_id: str | None = None


@dataclass
class Array:
    """One sbatch call: a job array of `items` (empty for an extra job), with its dependencies."""

    name: str
    items: list[Item] = field(default_factory=list)
    after_ok: list[Target] = field(default_factory=list)
    after_any: list[Target] = field(default_factory=list)
    extra: str | None = None  # the name of an extra job (the report), else None


def job_graph(
    plan: Plan,
    done: Collection[str],
    live: Mapping[str, str],
    *,
    skip_bench: bool = False,
    extra: Sequence[str] = (),
) -> list[Array]:
    """The arrays to submit, in submission order (module docstring). `done`: run ids with a finished
    copy; `live`: run id -> job id of the items an earlier submission still has queued or running."""
    todo = [i for i in plan.items if i.run_id not in done and i.run_id not in live]
    todo = [i for i in todo if not (skip_bench and i.kind == "bench")]
    pending = {i.run_id for i in todo}

    def target(rid: str) -> Target | None:
        if rid in pending:
            return Target(run_id=rid)
        return Target(job_id=live[rid]) if rid in live else None  # None: done, nothing to wait for

    arrays: dict[tuple[Target, ...], Array] = {}
    for item in (i for i in todo if i.kind == "train"):
        waits = tuple(t for t in (target(d) for d in item.deps) if t is not None)
        if waits not in arrays:
            arrays[waits] = Array(_stage_name(plan, waits), after_ok=list(waits))
        arrays[waits].items.append(item)
    out = sorted(arrays.values(), key=lambda a: bool(a.after_ok))  # stage 1 first (dicts keep order)
    trainings = [Target(run_id=i.run_id) for a in out for i in a.items]
    trainings += [Target(job_id=j) for rid, j in live.items() if plan.item(rid).kind == "train"]
    bench = [i for i in todo if i.kind == "bench"]
    if bench:
        out.append(Array("bench", bench, after_any=trainings))
    everything = trainings + [Target(run_id=i.run_id) for i in bench]
    everything += [Target(job_id=j) for rid, j in live.items() if plan.item(rid).kind == "bench"]
    out += [Array(name, after_any=list(everything), extra=name) for name in extra]
    return out


def _stage_name(plan: Plan, waits: tuple[Target, ...]) -> str:
    if not waits:
        return "stage 1"
    names = [plan.item(t.run_id).name if t.run_id else f"job {t.job_id}" for t in waits]
    return f"stage 2 (after {', '.join(names)})"


def dependency(array: Array, job_ids: Mapping[str, str]) -> str | None:
    """The sbatch `--dependency` of `array` (None: none). `job_ids`: run id -> job id of the items
    submitted so far in this round. A target whose job id is unknown (its array was refused) raises
    KeyError: the caller does not submit an array whose dependency it cannot state."""
    parts = []
    for kind, targets in (("afterok", array.after_ok), ("afterany", array.after_any)):
        ids = [t.job_id if t.job_id is not None else job_ids[t.run_id] for t in targets]
        if ids:
            parts.append(":".join([kind, *dict.fromkeys(ids)]))
    return ",".join(parts) or None
