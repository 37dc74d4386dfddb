"""Which runs a view shows and what it calls them (the `luseg view` model list).

Runs come from `luseg.runs.finished_runs`; one run per variant is kept (the lowest seed, said so),
sorted by `luseg.models.registry.display_rank` (the paper's order). A label is the run's model config
name plus the config keys that tell it apart from the other runs of that model (`luseg`,
`luseg-λ0`, `luseg-improved`) — the config name, not the registry's table label, because the label is
also the recording's entity key. A model's `title` is the name the report's tables give its run (the
sweep manifest's row label, else the registry's `display_label` plus what sets the run apart): the
sheet's columns use it, so a picture and a table name a model alike. `models_from_runs` (or
`models_from_labels`) turns them into the `Model`s a recording and the sheet draw: label, title,
entity-safe key, line colour.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.models.registry import display_rank
from luseg.runs import Run, finished_runs, imported_label, model_label, read_json, semantic_config

# Config keys that never name a variant (the seed is a repeat, the rest are shown another way).
LABEL_IGNORED = ("seed", "profile", "recipe", "model_config")
# Distinct line colours for up to ten models (then they repeat).
MODEL_COLORS = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip


def note(text: str) -> None:
    """A remark for the user on stderr (what the view left out and why)."""
    print(f"note: {text}", file=sys.stderr)


# --- finding runs ----------------------------------------------------------------------------------


def find_runs(path: str | Path) -> list[Run]:
    """A run folder itself, or the finished (DONE) runs of a sweep folder or a runs root of sweeps."""
    done, unfinished = finished_runs(path)
    if not done:
        raise LusegError(
            f"{path}: no finished run (a folder with config.yaml and DONE) in it or one level below"
        )
    if unfinished:
        note(f"{unfinished} unfinished run(s) under {path} left out (no DONE)")
    return done


# --- labels ----------------------------------------------------------------------------------------


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in d.items():
        if isinstance(value, Mapping) and value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value, sort_keys=True, default=str)
    return out


def _label_view(cfg: Mapping[str, Any]) -> dict[str, str]:
    """The flattened semantic config without the keys that never name a variant (seed, …)."""
    flat = _flatten(semantic_config(cfg))
    flat = {k: v for k, v in flat.items() if k not in LABEL_IGNORED}
    flat["recipe"] = json.dumps(cfg.get("recipe"))
    flat["profile"] = json.dumps(cfg.get("profile"))
    return flat


def _default_view(cfg: Mapping[str, Any]) -> dict[str, str] | None:
    """The same view of the plain resolved config (no overrides), if experiments/ still resolves it."""
    from luseg.config import resolve

    try:
        # The run's own recipe, so keys a recipe sets (augmentation, lr) do not count as overrides.
        plain = resolve(str(cfg["model_config"]), str(cfg["profile"]), str(cfg["recipe"]))
    except (LusegError, KeyError):
        return None
    view = _label_view(plain)
    view["recipe"] = json.dumps("reference")
    view.pop("profile")
    return view


def _format_part(key: str, raw: str) -> str:
    value = json.loads(raw)
    if isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, list):
        text = "x".join(str(v) for v in value)
    elif value is None:
        text = "none"
    else:
        text = str(value).lower() if isinstance(value, bool) else str(value)
    leaf = key.rsplit(".", 1)[-1]
    if leaf == "contrastive_weight":
        return f"λ{text}"
    if key in ("recipe", "profile"):
        return text
    return f"{leaf}={text}"


def _key_order(key: str) -> tuple[int, str]:
    return ({"recipe": 0, "profile": 1}.get(key, 3 if not key.startswith("model.") else 2), key)


def label_configs(cfgs: Sequence[Mapping[str, Any]]) -> list[str]:
    """Readable labels: the model name plus the keys that distinguish runs of the same model.

    A key is shown for a run only where it differs from the plain resolved config of that model
    (`luseg` vs `luseg-λ0`); where the experiments folder cannot resolve it, every distinguishing key
    is shown. Seeds never distinguish (see `select_runs`).
    """
    bases = [imported_label(c) or model_label(c) for c in cfgs]
    labels = list(bases)
    views = [_label_view(c) for c in cfgs]
    for base in sorted(set(bases)):
        members = [i for i, b in enumerate(bases) if b == base]
        keys = sorted({k for i in members for k in views[i]}, key=_key_order)
        varying = [k for k in keys if len({views[i].get(k) for i in members}) > 1]
        for i in members:
            default = _default_view(cfgs[i]) if varying else None
            parts = [
                _format_part(k, views[i].get(k, "null"))
                for k in varying
                if default is None or views[i].get(k, "null") != default.get(k, "null")
            ]
            labels[i] = "-".join([base, *parts])
    return labels


# --- one run per label, in the paper's order --------------------------------------------------------


def _seed(cfg: Mapping[str, Any]) -> int:
    try:
        return int(cfg.get("seed", 0))
    except (TypeError, ValueError):
        return 0


def _model_rank(cfg: Mapping[str, Any]) -> tuple[int, str]:
    return display_rank(str((cfg.get("model") or {}).get("name")))


def select_runs(runs: Sequence[Run]) -> list[tuple[str, Run]]:
    """(label, run) per model, in the paper's order: one run per label (the lowest seed; said so)."""
    cfgs = [r.read_config() for r in runs]
    by_id: dict[str, int] = {}
    for i, cfg in enumerate(cfgs):  # the same run id in two sweeps is the same run
        by_id.setdefault(json.dumps(semantic_config(cfg), sort_keys=True, default=str), i)
    keep = sorted(by_id.values())
    labels = label_configs([cfgs[i] for i in keep])
    chosen: dict[str, list[int]] = {}
    for label, i in zip(labels, keep):
        chosen.setdefault(label, []).append(i)
    out = []
    for label, members in chosen.items():
        members.sort(key=lambda i: (_seed(cfgs[i]), str(runs[i].path)))
        if len(members) > 1:
            seeds = ", ".join(str(_seed(cfgs[i])) for i in members)
            first = _seed(cfgs[members[0]])
            note(f"{label}: {len(members)} runs (seeds {seeds}); showing the first, seed {first}")
        out.append((label, runs[members[0]], cfgs[members[0]]))
    out.sort(key=lambda t: (_model_rank(t[2]), t[0]))
    return [(label, run) for label, run, _ in out]


# --- labels -> the models a recording draws ---------------------------------------------------------


def entity_key(label: str) -> str:
    """An entity-path part for `label`: word characters and '-' kept (λ too), anything else '_'."""
    return re.sub(r"[^\w\-]", "_", label) or "_"


@dataclass(frozen=True)
class Model:
    """One model of the recording: its label (entity key source), table title and line colour."""

    label: str
    key: str = ""
    color: tuple[int, int, int] = MODEL_COLORS[0]
    title: str = ""

    def __post_init__(self) -> None:
        if not self.key:
            object.__setattr__(self, "key", entity_key(self.label))
        if not self.title:
            object.__setattr__(self, "title", self.label)


def models_from_labels(labels: Sequence[str], titles: Sequence[str] | None = None) -> list[Model]:
    """Models with unique entity keys and one colour each, in the given order (titles default to labels)."""
    out: list[Model] = []
    used: set[str] = set()
    for i, label in enumerate(labels):
        key = entity_key(label)
        while key in used:
            key += "_"
        used.add(key)
        title = titles[i] if titles is not None else label
        out.append(Model(label, key, MODEL_COLORS[i % len(MODEL_COLORS)], title))
    return out


def models_from_runs(selected: Sequence[tuple[str, Run]]) -> list[Model]:
    """The models of `select_runs`' (label, run) pairs, titled as the report's tables name them."""
    return models_from_labels([label for label, _ in selected], table_labels(selected))


# --- table labels -----------------------------------------------------------------------------------


def manifest_label(run: Run, cfg: Mapping[str, Any]) -> str | None:
    """The row label of `run` in its sweep's manifest (`<sweep>/sweep-<profile>.json`), if it has one."""
    manifest = run.path.parent / f"sweep-{cfg.get('profile')}.json"
    if not manifest.is_file():
        return None
    for row in read_json(manifest).get("rows", []):
        if run.path.name in (row.get("run_id"), Path(str(row.get("path", ""))).name):
            return str(row["label"])
    return None


def table_labels(selected: Sequence[tuple[str, Run]]) -> list[str]:
    """What the report's tables call each run: the manifest's row label, else the report's own label
    from the config. Runs the tables would name alike (two variants outside any manifest) get their
    view label's distinguishing part added, so that no two columns read the same."""
    from luseg.report.collect import fallback_label

    cfgs = [run.read_config() for _, run in selected]
    titles = [manifest_label(run, c) or fallback_label(c) for (_, run), c in zip(selected, cfgs)]
    shared = {t for t in titles if titles.count(t) > 1}
    for i, ((label, _), cfg) in enumerate(zip(selected, cfgs)):
        base = imported_label(cfg) or model_label(cfg)
        if titles[i] in shared and label.startswith(f"{base}-"):
            titles[i] = f"{titles[i]} ({label[len(base) + 1 :]})"
    return titles
