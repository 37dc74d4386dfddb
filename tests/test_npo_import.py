"""`luseg data import-npo-samples` on the real NPO sample visualisations (shared/fixtures/npo_samples)."""

from __future__ import annotations

import filecmp
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import reference_fixture

import luseg.cli as cli
from data_tools.npo_import import (
    JET_NODES,
    NO_DEPTH_RGB,
    decode_depth,
    import_npo_samples,
    jet_colour,
    jet_position,
)
from luseg.data import NPO, check_dataset
from luseg.errors import DatasetError, LusegError

FIXTURE = reference_fixture("npo_samples")
# README table: background / negative / positive pixels of 147,456.
COUNTS = {
    "000164": (146211, 1245, 0),
    "000394": (139543, 7125, 788),
    "000795": (143311, 1599, 2546),
    "001179": (142321, 1811, 3324),
    "001495": (146634, 753, 69),
    "001787": (143009, 4447, 0),
    "002119": (131758, 15698, 0),
}

pytestmark = pytest.mark.skipif(not FIXTURE.is_dir(), reason="shared/fixtures/npo_samples not present")


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    dst = tmp_path_factory.mktemp("npo") / "out"
    summary = import_npo_samples(FIXTURE, dst)
    return dst, summary


def rgb_of(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[:, :, ::-1]


_BUILD = cli.build_parser


def run_cli(argv, monkeypatch, capfd):
    monkeypatch.setattr(
        cli, "build_parser", lambda: _BUILD(providers=("luseg.data.cli", "data_tools.npo_import"))
    )
    code = cli.main(argv)
    return (code, *capfd.readouterr())


def test_label_counts_match_the_readme_exactly(imported):
    dst, summary = imported
    for i, expected in COUNTS.items():
        label = cv2.imread(str(dst / "labels" / f"label{i}.png"), cv2.IMREAD_UNCHANGED)
        assert label.dtype == np.uint8 and label.shape == (288, 512)
        assert tuple(np.bincount(label.ravel(), minlength=3)) == expected, i
    assert tuple(summary.class_pixels) == tuple(np.sum(list(COUNTS.values()), axis=0))


def test_label_classes_follow_the_palette(imported):
    dst, _ = imported
    src = rgb_of(FIXTURE / "label" / "label000394.png")
    label = cv2.imread(str(dst / "labels" / "label000394.png"), cv2.IMREAD_UNCHANGED)
    assert (src[label == 1] == (192, 64, 0)).all() and (src[label == 2] == (64, 0, 128)).all()
    assert (src[label == 0] == 0).all()


def test_depth_zero_exactly_on_no_depth_colour(imported):
    dst, _ = imported
    for i in COUNTS:
        depth = cv2.imread(str(dst / "depth" / f"depth{i}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (288, 512)
        invalid = (rgb_of(FIXTURE / "depth" / f"depth{i}.png") == NO_DEPTH_RGB).all(axis=-1)
        np.testing.assert_array_equal(depth == 0, invalid)
        assert 0.42 <= invalid.mean() <= 0.71  # the samples are 42-70 % invalid


def test_depth_grows_with_distance_on_the_road(imported):
    dst, _ = imported
    for i in COUNTS:  # the road's bottom rows are near, rows toward the horizon are farther
        depth = cv2.imread(str(dst / "depth" / f"depth{i}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        rows = [np.median(depth[r][depth[r] > 0]) for r in (280, 240, 200)]
        assert rows[0] < rows[1] < rows[2], (i, rows)


def test_decoder_is_monotone_along_the_colour_map():
    t = np.linspace(0, 1, 2001)
    gradient = np.repeat(jet_colour(t)[None], 3, axis=0)  # a synthetic 3x2001 jet gradient image
    decoded = decode_depth(gradient, Path("gradient.png"))[0].astype(int)
    assert decoded[0] == 0  # t = 0 is the no-depth colour (0,0,131)
    assert (np.diff(decoded[1:]) >= 0).all() and decoded[-1] == 65535 and decoded[1] >= 1
    distinct = np.unique(jet_colour(t), axis=0, return_index=True)[1]
    assert (
        len(np.unique(decoded[np.sort(distinct)][1:])) == len(distinct) - 1
    )  # distinct colours, distinct depth
    pos, dist = jet_position(jet_colour(t))
    assert np.abs(pos - t).max() < 1 / 250 and dist.max() < 1.0
    assert (jet_colour(np.array([0.0, 1.0])) == JET_NODES[[0, -1]]).all()


def test_fixture_colours_lie_on_the_map():
    colours = np.unique(rgb_of(FIXTURE / "depth" / "depth000394.png").reshape(-1, 3), axis=0)
    _, dist = jet_position(colours)
    assert len(colours) == 255 and dist.max() < 1.0


def test_rgb_is_byte_identical_and_splits(imported):
    dst, summary = imported
    for i in COUNTS:
        assert filecmp.cmp(FIXTURE / "left" / f"left{i}.png", dst / "left" / f"left{i}.png", shallow=False)
    assert (dst / "test.txt").read_text().split() == sorted(COUNTS) == summary.ids
    assert (dst / "train.txt").read_text() == "" and (dst / "validation.txt").read_text() == ""
    assert not list(dst.rglob(".*"))  # no temporary files left behind


def test_imported_dataset_passes_check_and_loads(imported):
    dst, _ = imported
    # Evaluation-only samples: the empty train/validation splits fail a full check, the test
    # split passes.
    with pytest.raises(DatasetError, match=r"train\.txt: empty split"):
        check_dataset(dst, "npo")
    assert check_dataset(dst, "npo", splits=("test",)).summary() == "ok: 7 samples (test 7); scenes: none"
    ds = NPO(dst, "test", size=(288, 512))
    item = ds[2]
    assert item["name"] == "000795" and item["dataset"] == "npo"
    assert tuple(np.bincount(item["label"].numpy().ravel(), minlength=3)) == COUNTS["000795"]
    assert float(item["depth"].max()) == pytest.approx(1.0) and ds.depth_metres(2) is None


def test_cli_import_then_check(tmp_path, monkeypatch, capfd):
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(["data", "import-npo-samples", str(FIXTURE), str(out)], monkeypatch, capfd)
    assert code == 0 and stderr == "" and stdout.startswith(f"imported 7 NPO sample frames into {out}")
    code, stdout, _ = run_cli(
        ["data", "check", str(out), "--layout", "npo", "--split", "test"], monkeypatch, capfd
    )
    assert code == 0 and stdout.startswith("ok: 7 samples")
    # A non-empty destination is refused, and accepted with --overwrite.
    code, stdout, stderr = run_cli(["data", "import-npo-samples", str(FIXTURE), str(out)], monkeypatch, capfd)
    assert code == 2 and stderr == f"error: {out}: not empty (pass --overwrite to write into it)\n"
    argv = ["data", "import-npo-samples", str(FIXTURE), str(out), "--overwrite"]
    assert run_cli(argv, monkeypatch, capfd)[0] == 0


def copy_fixture(tmp_path, ids=("000164", "001179")):
    src = tmp_path / "src"
    for folder, prefix in (("left", "left"), ("depth", "depth"), ("label", "label")):
        (src / folder).mkdir(parents=True)
        for i in ids:
            shutil.copy(FIXTURE / folder / f"{prefix}{i}.png", src / folder / f"{prefix}{i}.png")
    return src


def test_unknown_label_colour_is_rejected(tmp_path, monkeypatch, capfd):
    src = copy_fixture(tmp_path)
    path = src / "label" / "label001179.png"
    image = cv2.imread(str(path))
    image[20, 10] = (3, 2, 1)  # BGR, i.e. RGB (1, 2, 3)
    cv2.imwrite(str(path), image)
    with pytest.raises(
        DatasetError, match=r"label001179\.png: unknown label colour RGB \(1, 2, 3\) at pixel x=10, y=20"
    ):
        import_npo_samples(src, tmp_path / "a")
    code, _, stderr = run_cli(
        ["data", "import-npo-samples", str(src), str(tmp_path / "b")], monkeypatch, capfd
    )
    assert code == 2 and stderr.startswith(f"error: {path}: unknown label colour") and stderr.count("\n") == 1
    assert not (tmp_path / "b" / "test.txt").exists()  # an aborted import never looks complete


def test_off_map_depth_colour_is_rejected(tmp_path):
    src = copy_fixture(tmp_path)
    path = src / "depth" / "depth000164.png"
    image = cv2.imread(str(path))
    image[5, 6] = (128, 128, 128)  # grey is far from every jet colour
    cv2.imwrite(str(path), image)
    with pytest.raises(
        DatasetError, match=r"depth000164\.png: colour RGB \(128, 128, 128\) at pixel x=6, y=5"
    ):
        import_npo_samples(src, tmp_path / "out")


def test_general_frames_and_missing_partners(tmp_path):
    """Other frames of the same kind: any id, any size, synthetic colours from the same maps."""
    src = tmp_path / "src"
    h, w = 30, 40
    t = np.tile(np.linspace(0, 1, w), (h, 1))
    label_rgb = np.zeros((h, w, 3), np.uint8)
    label_rgb[10:20, 5:15] = (192, 64, 0)
    label_rgb[2:4, 30:35] = (64, 0, 128)
    rng = np.random.default_rng(0)
    for folder, prefix, image in (
        ("left", "left", rng.integers(0, 256, (h, w, 3), dtype=np.uint8)),
        ("depth", "depth", jet_colour(t)),
        ("label", "label", label_rgb),
    ):
        (src / folder).mkdir(parents=True)
        cv2.imwrite(str(src / folder / f"{prefix}frame7.png"), np.ascontiguousarray(image[:, :, ::-1]))
    summary = import_npo_samples(src, tmp_path / "out")
    assert summary.ids == ["frame7"] and tuple(summary.class_pixels) == (h * w - 100 - 10, 100, 10)
    depth = cv2.imread(str(tmp_path / "out" / "depth" / "depthframe7.png"), cv2.IMREAD_UNCHANGED)
    assert (depth[:, 0] == 0).all() and (np.diff(depth.astype(int), axis=1) > 0).all()
    assert check_dataset(tmp_path / "out", "npo", splits=("test",)).total == 1
    (src / "label" / "labelframe7.png").rename(src / "label" / "labelother.png")
    with pytest.raises(DatasetError, match=r"labelframe7\.png: missing file"):
        import_npo_samples(src, tmp_path / "out2")
    with pytest.raises(LusegError, match="not empty"):
        import_npo_samples(src, tmp_path / "out")
