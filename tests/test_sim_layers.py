"""The simulator below `luseg.config`: it reads its presets with the foundation's YAML reader (the one the
configs use), and the dataset folder's lock it no longer imports is the one its caller passes in."""

import contextlib
from pathlib import Path

import pytest

from data_tools.sim import scenes
from data_tools.sim.simulate import simulate
from luseg import config, yamlfile
from luseg.errors import LusegError


def test_presets_and_configs_share_one_reader_merge_and_hash():
    assert scenes.load_yaml is config.load_yaml is yamlfile.load_yaml
    assert scenes.merge is config.merge is yamlfile.merge
    base = {"defaults": {"mix": {"HF": 1, "LR": 2}, "camera": {"width": 640}}}
    merged = yamlfile.merge(base, {"defaults.mix.HF": 3, "defaults": {"camera": {"height": 64}}})
    assert merged == {"defaults": {"mix": {"HF": 3, "LR": 2}, "camera": {"width": 640, "height": 64}}}
    assert (
        config.config_hash(merged)
        == yamlfile.stable_hash(merged)
        == yamlfile.stable_hash(dict(reversed(merged.items())))
    )
    with pytest.raises(LusegError, match="conflicts with a non-mapping value"):
        yamlfile.merge({}, {"a": 1, "a.b": 2})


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
