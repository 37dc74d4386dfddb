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
    write(tmp_path / "recipes/r.yaml", "train: {epochs: 200, lr: 0.01}\n")
    write(tmp_path / "profiles/cpu.yaml", "train: {epochs: 4}\ndata: {size: [64, 96]}\n")
    cfg = resolve("m", "cpu", "reference", {"train": {"lr": 0.1}}, experiments=tmp_path)
    assert cfg["model"] == {"name": "m", "depth": 18}
    assert cfg["train"] == {"epochs": 4, "lr": 0.1}
    assert cfg["profile"] == "cpu" and cfg["recipe"] == "reference"
    assert config_hash(cfg) == config_hash(dict(reversed(list(cfg.items()))))
    with pytest.raises(LusegError, match="no recipe"):
        resolve("m", "cpu", "improved", experiments=tmp_path)
    with pytest.raises(LusegError, match="no model config"):
        resolve("nope", experiments=tmp_path)
