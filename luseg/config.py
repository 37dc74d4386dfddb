"""Experiment configs: YAML files under `experiments/`, merged into one resolved dict per run.

Resolution order (later wins):
  1. `experiments/models/<model>.yaml` — its `model:` section (the registry config) and defaults; a
     variant's YAML may start with `extends: <model>` and give only what differs (one level);
  2. the recipe the model YAML names under `recipes: {<recipe>: <file>}` (optimizer, schedule, epochs,
     loss weights, augmentation; `reference` follows each paper's code);
  3. `experiments/profiles/<profile>.yaml` (`smoke` / `cpu` / `paper`: image size, dataset size, epochs);
     a profile's `recipe:` key names the recipe used when none is given (cpu: the `cpu` recipes);
  4. the model YAML's `profiles: {<profile>: {...}}` block (e.g. a smaller backbone for `cpu`); a
     profile's `model_profile:` key borrows another profile's block (gpu: the cpu-sized backbones);
  5. `--set key.sub=value` overrides (values parsed as YAML).
Keys may be dotted (`model.encoder_depth: 18`) anywhere. The resolved dict is what a run stores in
`config.yaml` and hashes into its run id.

Each setting has one home, so an edit lands where a reader looks for it:
  model YAML  what the network is: its architecture and loss hyper-parameters (λ, τ, ...) and, per
              profile, its backbone size;
  recipe      how it is trained: optimiser, schedule, epochs, batch size, augmentation, depth encoding,
              and the recipe's named deviations from the model (a recipe never repeats a model value:
              tests/test_config.py checks it);
  profile     the compute budget: image size, dataset folder, data limit, workers (smoke also caps
              epochs and batch size, gpu sets bf16);
  --set       one run's change.
After merging, `luseg.config_schema` refuses any key that no layer defines (with the closest valid
key) and any value of the wrong type, before a command writes anything.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from luseg.config_schema import check_config, check_keys
from luseg.errors import LusegError
from luseg.yamlfile import expand_dotted, load_yaml, merge, stable_hash  # noqa: F401 (re-exported)

# The experiment YAMLs: the repository's experiments/ in a checkout (luseg/experiments links to it), the
# copy inside the package after a non-editable install; LUSEG_EXPERIMENTS names another folder.
EXPERIMENTS = Path(os.environ.get("LUSEG_EXPERIMENTS") or Path(__file__).resolve().parent / "experiments")


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """['train.epochs=3', 'model.contrast_source=rgb'] -> nested dict (values parsed as YAML)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise LusegError(f"--set {item!r}: expected key=value")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        out = merge(out, {key.strip(): value})
    return out


def load_model_spec(model_file: Path) -> dict[str, Any]:
    """A model YAML; `extends: <model>` (one level) puts it over that model's YAML, so that a variant is
    written as its differences only (deep merge: a mapping merges key by key, any other value replaces)."""
    spec = load_yaml(model_file)
    parent = spec.pop("extends", None)
    if parent is None:
        return spec
    parent_file = model_file.parent / f"{parent}.yaml"
    if not isinstance(parent, str) or "/" in parent or not parent_file.is_file():
        raise LusegError(
            f"{model_file}: extends {parent!r}, which is not a model config in {model_file.parent}"
        )
    base = load_yaml(parent_file)
    if "extends" in base:
        raise LusegError(f"{model_file}: extends {parent!r}, which extends another model (one level only)")
    return merge(base, spec)


def profile_recipe(profile: str, experiments: Path = EXPERIMENTS) -> str:
    """The recipe a profile trains with when none is named: its `recipe:` key, else `reference`."""
    path = experiments / "profiles" / f"{profile}.yaml"
    return str((load_yaml(path) if path.is_file() else {}).get("recipe") or "reference")


def resolve(
    model: str,
    profile: str = "cpu",
    recipe: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    experiments: Path = EXPERIMENTS,
) -> dict[str, Any]:
    """The fully resolved config of one run of `model` under `profile` with `recipe` (None: the profile's)."""
    model_file = experiments / "models" / f"{model}.yaml"
    if not model_file.exists():
        known = sorted(p.stem for p in (experiments / "models").glob("*.yaml"))
        raise LusegError(f"no model config {model_file} (known: {', '.join(known)})")
    spec = load_model_spec(model_file)
    recipes = spec.pop("recipes", {}) or {}
    per_profile = spec.pop("profiles", {}) or {}
    profile_file = experiments / "profiles" / f"{profile}.yaml"
    if not profile_file.is_file():
        known = sorted(p.stem for p in (experiments / "profiles").glob("*.yaml"))
        raise LusegError(f"no profile {profile!r} ({profile_file}; known: {', '.join(known) or 'none'})")
    profile_cfg = load_yaml(profile_file)
    recipe = recipe or str(profile_cfg.get("recipe") or "reference")
    profile_cfg.pop("recipe", None)
    sizes_of = str(profile_cfg.pop("model_profile", None) or profile)  # whose per-model backbone sizes
    if recipe not in recipes:
        raise LusegError(f"{model_file}: no recipe {recipe!r} (has: {', '.join(recipes) or 'none'})")
    cfg = merge(spec, load_yaml(experiments / recipes[recipe]))
    cfg = merge(cfg, profile_cfg)
    cfg = merge(cfg, per_profile.get(sizes_of, {}) or {})
    cfg = merge(cfg, overrides or {})
    cfg.update(profile=profile, recipe=recipe, model_config=model)
    check_keys(cfg)
    check_config(cfg)
    return cfg


def config_hash(cfg: Mapping[str, Any], length: int = 10) -> str:
    """Short stable hash of a resolved config (sorted-key JSON), the basis of run ids."""
    return stable_hash(cfg, length)


def dump_yaml(cfg: Mapping[str, Any]) -> str:
    return yaml.safe_dump(dict(cfg), sort_keys=True, default_flow_style=False)
