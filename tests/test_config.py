from pathlib import Path

import pytest

from luseg.config import config_hash, merge, parse_overrides, resolve
from luseg.errors import LusegError


def test_merge_deep_and_dotted():
    base = {"model": {"name": "x", "depth": 152}, "train": {"lr": 0.01}}
    out = merge(base, {"model.depth": 18, "train": {"epochs": 3}})
    assert out == {"model": {"name": "x", "depth": 18}, "train": {"lr": 0.01, "epochs": 3}}
    assert base["model"]["depth"] == 152  # inputs untouched


def test_parse_overrides_types():
    out = parse_overrides(["train.epochs=3", "model.contrast_source=rgb", "data.size=[64, 96]", "a.b=null"])
    assert out == {
        "train": {"epochs": 3},
        "model": {"contrast_source": "rgb"},
        "data": {"size": [64, 96]},
        "a": {"b": None},
    }
    with pytest.raises(LusegError, match="expected key=value"):
        parse_overrides(["oops"])


def write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_resolve_order(tmp_path):
    write(
        tmp_path / "models/m.yaml",
        "model: {name: m, depth: 152}\nrecipes: {reference: recipes/r.yaml}\n"
        "profiles: {cpu: {model.depth: 18}}\n",
    )
    write(tmp_path / "recipes/r.yaml", "train: {epochs: 200, optimizer: {lr: 0.01}}\n")
    write(tmp_path / "profiles/cpu.yaml", "train: {epochs: 4}\ndata: {size: [64, 96]}\n")
    cfg = resolve("m", "cpu", "reference", {"train": {"optimizer": {"lr": 0.1}}}, experiments=tmp_path)
    assert cfg["model"] == {"name": "m", "depth": 18}
    assert cfg["train"] == {"epochs": 4, "optimizer": {"lr": 0.1}}
    assert cfg["profile"] == "cpu" and cfg["recipe"] == "reference"
    assert config_hash(cfg) == config_hash(dict(reversed(list(cfg.items()))))
    with pytest.raises(LusegError, match="no recipe"):
        resolve("m", "cpu", "improved", experiments=tmp_path)
    with pytest.raises(LusegError, match="no model config"):
        resolve("nope", experiments=tmp_path)


# --- the schema: unknown keys and typos are refused with the closest valid key -------------------------


@pytest.mark.parametrize(
    ("model", "override", "message"),
    [
        ("potcrackseg", "backbone=mit_b4", "unknown config key 'backbone' (did you mean 'model.backbone'?)"),
        ("luseg", "train.epoch=3", "unknown config key 'train.epoch' (did you mean 'train.epochs'?)"),
        (
            "luseg",
            "model.temprature=0.1",
            "unknown config key 'model.temprature' of model 'luseg' (did you mean 'model.temperature'?)",
        ),
        ("inconseg", "model.temperature=0.1", "unknown config key 'model.temperature' of model 'inconseg'"),
        ("luseg", "data.augment.flip=0.5", "did you mean 'data.augment.hflip'?"),
        ("luseg", "train.epochs=abc", "train.epochs: expected an integer >= 1, got 'abc'"),
    ],
)
def test_typos_and_bad_values_are_refused_naming_the_key(model, override, message):
    with pytest.raises(LusegError) as err:
        resolve(model, "smoke", overrides=parse_overrides([override]))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_valid_keys_still_work():
    cfg = resolve("potcrackseg", "paper", overrides=parse_overrides(["model.backbone=b4", "train.epochs=3"]))
    assert cfg["model"]["backbone"] == "b4" and cfg["train"]["epochs"] == 3
    # a key the LuSeg decoder collects through **options is part of its schema too
    assert resolve("luseg_gated", "cpu")["model"]["head_bias"] is True


def test_a_typo_in_a_yaml_file_is_refused_too(tmp_path):
    import shutil

    from luseg.config import EXPERIMENTS

    shutil.copytree(EXPERIMENTS, tmp_path / "exp")
    recipe = tmp_path / "exp/recipes/inconseg_cpu.yaml"
    recipe.write_text(recipe.read_text().replace("epochs:", "epoch:", 1))
    with pytest.raises(LusegError, match=r"unknown config key 'train\.epoch'"):
        resolve("inconseg", "cpu", experiments=tmp_path / "exp")


def test_the_cli_exits_2_with_one_line(capsys):
    from luseg.cli import main

    assert main(["params", "potcrackseg", "--profile", "paper", "--set", "backbone=mit_b4"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: unknown config key 'backbone' (did you mean 'model.backbone'?)"


def _leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict) and value:
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def test_a_recipe_writes_a_model_key_only_to_change_it():
    """Each setting is written in one layer: a recipe's `model:` entries are deliberate deviations from the
    model YAML, never copies (a copy would silently override an edit of experiments/models/<m>.yaml)."""
    from luseg.config import EXPERIMENTS, expand_dotted, load_yaml

    for model_file in sorted((EXPERIMENTS / "models").glob("*.yaml")):
        spec = load_yaml(model_file)
        model = _leaves(expand_dotted(spec.get("model") or {}))
        for recipe in (spec.get("recipes") or {}).values():
            written = _leaves(expand_dotted(load_yaml(EXPERIMENTS / recipe).get("model") or {}))
            copies = [k for k, v in written.items() if k in model and model[k] == v]
            assert not copies, f"{recipe} repeats {copies} of {model_file.name}"


def test_the_gpu_profile_borrows_the_cpu_backbones_at_240x320():
    """The gpu profile cannot be run here, but its configs can: every model resolves, with the cpu-sized
    backbone and recipe, at 240x320, under bf16 autocast and channels_last."""
    for model in ("luseg", "luseg_rgb", "inconseg", "potcrackseg", "clft"):
        gpu, cpu = resolve(model, "gpu"), resolve(model, "cpu")
        assert gpu["model"] == cpu["model"] and gpu["recipe"] == "cpu"
        assert gpu["data"]["size"] == [240, 320] and gpu["data"]["root"] != cpu["data"]["root"]
        assert gpu["train"]["precision"] == "bf16" and gpu["train"]["channels_last"] is True
