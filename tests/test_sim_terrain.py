"""Terrain statistics: fractal regolith, crater and rock size-frequency sampling."""

import numpy as np
import pytest

from data_tools.sim import craters, rocks
from data_tools.sim.terrain import relief


def rms_diff(h: np.ndarray, lag: int) -> float:
    dx = h[:, lag:] - h[:, :-lag]
    dy = h[lag:, :] - h[:-lag, :]
    return float(np.sqrt(0.5 * ((dx**2).mean() + (dy**2).mean())))


@pytest.mark.parametrize(("hurst", "nu"), [(0.7, 0.025), (0.85, 0.07)])
def test_fbm_has_the_requested_roughness_and_hurst_exponent(hurst, nu):
    vals, ratios = [], []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        _, h = relief(512, 0.025, 256, 0.25, hurst, nu, 2.0, 0.0, rng, np.random.default_rng(seed + 10))
        inner = h[64:-64, 64:-64]
        vals.append(rms_diff(inner, 40))  # 1 m lag
        ratios.append(rms_diff(inner, 40) / rms_diff(inner, 10))
    assert np.mean(vals) == pytest.approx(nu, rel=0.15)  # per-tile scatter is ~12 %: 8 tiles
    # self-affine: nu(4 dx) / nu(dx) = 4^H
    assert np.log(np.mean(ratios)) / np.log(4.0) == pytest.approx(hurst, abs=0.08)


def test_crater_counts_follow_the_trask_equilibrium():
    area, d_min, d_max = 2500.0, 0.5, 8.0
    rng = np.random.default_rng(0)
    runs = [craters.sample_power_law(craters.TRASK_C, 2.0, d_min, d_max, area, rng) for _ in range(20)]
    expected = craters.TRASK_C * area * (d_min**-2 - d_max**-2)
    assert np.mean([len(r) for r in runs]) == pytest.approx(expected, rel=0.05)
    d = np.concatenate(runs)
    assert d.min() >= d_min and d.max() <= d_max
    # N(>2 m) / N(>1 m) = 1/4 for the D^-2 law
    assert (d > 2).sum() / (d > 1).sum() == pytest.approx(
        0.25 * (1 - (1 / 8) ** 2 * 4) / (1 - 1 / 64), rel=0.1
    )


@pytest.mark.parametrize("model", ["viper", "haworth", "golombek"])
def test_rock_models_give_the_tabulated_densities(model):
    # rocks per 100 m² with D >= 0.2 m: VIPER 1.6, Haworth 15, Golombek-Rapp k = 0.05: 24
    params = {"model": model, "golombek_k": 0.05, "density_scale": 1.0}
    want = {"viper": 1.6, "haworth": 15.0, "golombek": 24.0}[model]
    d = rocks.sample_sizes(params, 0.2, 5.0, 100.0 * 200, np.random.default_rng(1))
    assert len(d) / 200 == pytest.approx(want, rel=0.12)
    assert np.all(np.diff(d) <= 0)  # descending: big rocks stamped first
