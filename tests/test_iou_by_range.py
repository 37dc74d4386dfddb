"""experiments/iou_by_range.py: every labelled pixel with depth lands in exactly one distance band."""

from __future__ import annotations

import numpy as np
from conftest import experiment_script, random_weight_run

from luseg.data.build import build_dataset


def script():
    return experiment_script("iou_by_range")


def test_bands_split_the_whole_frame_counts(tmp_path):
    ibr = script()
    run = random_weight_run(tmp_path, n_train=1, n_test=3)
    bands = ibr.band_counts(run.path, [0.0, 5.0, 10.0], "test", None)
    whole = ibr.band_counts(run.path, [0.0], "test", None)[0]
    assert (bands.sum(0) == whole).all()
    assert all(b.sum() > 0 for b in bands)  # the toy ground runs from 3 m (bottom) to 20 m (top)
    dataset = build_dataset(run.read_config()["data"], "test", train=False)
    labelled = sum(int((dataset[i]["label"].numpy() != 255).sum()) for i in range(len(dataset)))
    assert whole.sum() == labelled  # the toy has depth everywhere: no pixel is left out
    assert np.isnan(ibr.iou(np.zeros((3, 3)), 1)) and ibr.iou(np.eye(3), 2) == 100.0


def test_main_prints_one_row_per_run_and_band(tmp_path, capsys):
    ibr = script()
    run = random_weight_run(tmp_path, n_train=1, n_test=2)
    assert ibr.main([f"rgb={run.path},{run.path}", "--bands", "0,10"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| rgb |")]
    assert [r.split("|")[2].strip() for r in rows] == ["0-10 m", ">= 10 m"]
