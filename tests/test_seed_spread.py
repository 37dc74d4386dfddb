"""experiments/seed_spread.py: it tells training noise from the model × test-terrain interaction."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import experiment_script


def script():
    return experiment_script("seed_spread")


def matrix(hit: float, pixels: int = 10_000) -> np.ndarray:
    """3-class counts where a share `hit` of each obstacle class is found (the rest called background)."""
    m = np.zeros((3, 3), np.int64)
    m[0, 0] = 8 * pixels
    for k in (1, 2):
        m[k, k] = round(hit * pixels)
        m[k, 0] = pixels - m[k, k]
    return m


def test_a_seed_that_is_better_everywhere_is_all_training_noise():
    ss = script()
    quality = [0.3, 0.5, 0.4]  # per seed, the same on every terrain
    counts = np.stack([np.stack([matrix(q) for _ in range(20)]) for q in quality])
    out = ss.spread(counts, halves=50)
    assert out["interaction_share"] == pytest.approx(0.0, abs=1e-9)
    assert out["training_std"] == pytest.approx(out["std"])
    assert out["std"] == pytest.approx(np.std([100 * q for q in quality], ddof=1), rel=1e-6)


def test_terrain_luck_alone_is_all_interaction():
    ss = script()
    rng = np.random.default_rng(1)
    # Every seed is the same network in expectation; each (seed, terrain) pair draws its own quality.
    counts = np.stack([np.stack([matrix(q) for q in rng.uniform(0.1, 0.7, 40)]) for _ in range(12)])
    out = ss.spread(counts, halves=400)
    assert out["interaction_share"] > 0.7
    assert out["training_std"] < 0.6 * out["std"]
    assert out["std_twice_the_terrains"] < out["std"]


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    ss = script()
    assert ss.main([f"row={tmp_path / 'nothing'},{tmp_path / 'else'}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
