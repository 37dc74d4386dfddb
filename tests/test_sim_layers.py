"""The simulator below `luseg.config`: its own YAML reading, merging and hashing agree with the config
layer's, and the dataset folder's lock it no longer imports is the one its caller passes in."""

import contextlib
from pathlib import Path

import pytest

from data_tools.sim import yamlfile
from data_tools.sim.simulate import simulate
from luseg import config
from luseg.errors import LusegError

BASE = {"defaults": {"mix": {"HF": 1, "LR": 2}, "camera": {"width": 640}}, "families": {"HF": {"a": [1, 2]}}}
OVERRIDES = [
    {"defaults.mix.HF": 3},
    {"defaults": {"camera": {"width": 96, "height": 64}}},
    {"families": {"HF": {"a": 5}}, "new": None},
]


@pytest.mark.parametrize("override", OVERRIDES)
def test_merge_and_hash_agree_with_the_config_layer(override):
    merged = yamlfile.merge(BASE, override)
    assert merged == config.merge(BASE, override)
    assert yamlfile.stable_hash(merged) == config.config_hash(merged)
    assert yamlfile.stable_hash(merged, length=16) == config.config_hash(merged, length=16)


def message(call, *args) -> str:
    """The one-line error of `call(*args)` ("" when it returns)."""
    try:
        call(*args)
    except LusegError as err:
        return str(err)
    return ""


def test_a_dotted_key_against_a_value_is_the_same_error():
    bad = {"a": 1, "a.b": 2}
    assert message(yamlfile.merge, {}, bad) == message(config.merge, {}, bad) != ""


@pytest.mark.parametrize("text", ["a: [1, 2\n", "- 1\n- 2\n", "", "a: {b: 1}\n", None])
def test_load_yaml_agrees_with_the_config_layer(tmp_path, text):
    path = tmp_path / "presets.yaml"
    if text is not None:  # None: no file
        path.write_text(text)
    assert message(yamlfile.load_yaml, path) == message(config.load_yaml, path)
    if not message(config.load_yaml, path):
        assert yamlfile.load_yaml(path) == config.load_yaml(path)


def test_simulate_holds_the_lock_it_is_given(tmp_path, monkeypatch):
    """The lock is taken before the first file and released after simulate.json, the last one."""
    events = []

    @contextlib.contextmanager
    def lock(root):
        events.append(("take", Path(root)))
        yield
        events.append(("release", sorted(p.name for p in Path(root).iterdir())))

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        "defaults:\n  terrain: {size: 384, coarse_size: 256}\n  trajectory: {frames_per_terrain: 3}\n"
    )
    out = tmp_path / "sim"
    simulate(out, frames=3, size="16x16", scene_list="HF", workers=1, config=cfg, progress=False, lock=lock)
    assert events[0] == ("take", out)
    assert events[1][0] == "release" and "simulate.json" in events[1][1]
    assert len(events) == 2
