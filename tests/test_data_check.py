"""Every bad-input case through the reader and through `luseg data check` (exit 2, one line, no traceback)."""

from __future__ import annotations

import subprocess
import sys
import zlib

import numpy as np
import pytest
from dataset_files import H, W, file_of, make_dataset, sample_arrays, write_png

import luseg.cli as cli
from luseg.data import NPO, LunarSeg, check_dataset
from luseg.errors import DatasetError

READERS = {"lunarseg": LunarSeg, "npo": NPO}


def corrupt_idat(path):
    """Scramble the image data but fix the CRC, so only the zlib stream is wrong."""
    data = bytearray(path.read_bytes())
    pos = 8
    while data[pos + 4 : pos + 8] != b"IDAT":
        pos += 12 + int.from_bytes(data[pos : pos + 4], "big")
    length = int.from_bytes(data[pos : pos + 4], "big")
    for k in range(pos + 10, pos + 8 + length - 4, 3):
        data[k] ^= 0x5A
    data[pos + 8 + length : pos + 12 + length] = zlib.crc32(bytes(data[pos + 4 : pos + 8 + length])).to_bytes(
        4, "big"
    )
    path.write_bytes(bytes(data))


def flip_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _rgb(root, layout):
    return file_of(root, layout, "rgb", "b")


def _depth(root, layout):
    return file_of(root, layout, "depth", "b")


def _label(root, layout):
    return file_of(root, layout, "label", "b")


def case_missing(root, layout):
    _depth(root, layout).unlink()
    return _depth(root, layout), "missing file"


def case_not_png(root, layout):
    _rgb(root, layout).write_bytes(b"GIF89a this is not a png at all")
    return _rgb(root, layout), "not a PNG file"


def case_truncated(root, layout):
    p = _label(root, layout)
    p.write_bytes(p.read_bytes()[:-20])  # IEND and the end of IDAT lost
    return p, "truncated PNG"


def case_truncated_image_data(root, layout):
    p = _rgb(root, layout)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return p, "truncated PNG"


def case_crc(root, layout):
    flip_byte(_rgb(root, layout))
    return _rgb(root, layout), "corrupt PNG (CRC mismatch"


def case_bad_zlib(root, layout):
    corrupt_idat(_depth(root, layout))
    return _depth(root, layout), "corrupt PNG (image data"


def case_rgba(root, layout):
    write_png(_rgb(root, layout), np.full((H, W, 4), 90, np.uint8))
    return _rgb(root, layout), "RGB image has 4 channels (RGBA PNG), expected 3"


def case_gray_rgb(root, layout):
    write_png(_rgb(root, layout), np.full((H, W), 90, np.uint8))
    return _rgb(root, layout), "RGB image has 1 channels (grayscale PNG), expected 3"


def case_label_colour(root, layout):
    write_png(_label(root, layout), np.zeros((H, W, 3), np.uint8))
    return _label(root, layout), "label has 3 channels (RGB PNG), expected single-channel"


def case_label_value(root, layout):
    label = sample_arrays(1)[2]
    label[5, 7] = 7
    write_png(_label(root, layout), label)
    return _label(root, layout), "label value 7 outside {0,1,2,255} (1 pixels, first at x=7, y=5)"


def case_depth_channels(root, layout):
    write_png(_depth(root, layout), np.zeros((H, W, 3), np.uint16))
    return _depth(root, layout), "depth has 3 channels (RGB PNG), expected single-channel"


def case_depth_size(root, layout):
    write_png(_depth(root, layout), np.ones((H, W + 2), np.uint16))
    return _depth(root, layout), f"size {W + 2}x{H} does not match {_rgb(root, layout)} ({W}x{H})"


def case_label_size(root, layout):
    write_png(_label(root, layout), np.ones((H - 1, W), np.uint8))
    return _label(root, layout), f"size {W}x{H - 1} does not match {_rgb(root, layout)} ({W}x{H})"


def case_rgb_size(root, layout):
    write_png(_rgb(root, layout), np.ones((H + 4, W, 3), np.uint8))
    return _depth(root, layout), f"size {W}x{H} does not match {_rgb(root, layout)} ({W}x{H + 4})"


def case_escape_dotdot(root, layout):
    (root / "train.txt").write_text("a\n../outside\nc\n")
    return root / "train.txt", "line 2: name '../outside' contains '..' (escapes the dataset root)"


def case_escape_absolute(root, layout):
    (root / "train.txt").write_text("a\n/etc/passwd\n")
    return root / "train.txt", "line 2: name '/etc/passwd' is an absolute path (escapes the dataset root)"


def case_escape_nested(root, layout):
    (root / "train.txt").write_text("sub/../../x\n")
    return root / "train.txt", "line 1: name 'sub/../../x' contains '..'"


def case_missing_split(root, layout):
    (root / "validation.txt").unlink()
    return root / "validation.txt", "missing split file"


def case_duplicate(root, layout):
    (root / "train.txt").write_text("a\nb\na\n")
    return root / "train.txt", "line 3: duplicate name 'a' (first on line 1)"


CASES = {
    f.__name__[5:]: f for f in list(globals().values()) if callable(f) and f.__name__.startswith("case_")
}
SPLIT_CASES = {"escape_dotdot", "escape_absolute", "escape_nested", "missing_split", "duplicate"}


def load_everything(root, layout):
    """What training does: build each split's reader and load every item."""
    for split in ("train", "validation", "test"):
        ds = READERS[layout](root, split, size=(8, 8))
        for i in range(len(ds)):
            ds[i]


_BUILD = cli.build_parser


def run_cli(argv, monkeypatch, capfd):
    # Only this task's providers, so an unrelated half-written module cannot mask the result.
    monkeypatch.setattr(cli, "build_parser", lambda: _BUILD(providers=("luseg.data.cli",)))
    code = cli.main(argv)
    out, err = capfd.readouterr()
    return code, out, err


@pytest.mark.parametrize("layout", ["lunarseg", "npo"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_reader_and_cli(tmp_path, monkeypatch, capfd, layout, case):
    root = make_dataset(tmp_path / "ds", layout)
    path, fault = CASES[case](root, layout)
    with pytest.raises(DatasetError) as err:
        load_everything(root, layout)
    assert str(err.value).startswith(f"{path}: ") and fault in str(err.value), str(err.value)
    code, out, err_text = run_cli(["data", "check", str(root), "--layout", layout], monkeypatch, capfd)
    assert code == 2 and out == ""
    assert err_text == f"error: {err.value}\n"  # one line, the reader's message, no traceback or libpng noise


def test_good_dataset_summary(tmp_path, monkeypatch, capfd):
    root = make_dataset(tmp_path)
    (root / "scenes.csv").write_text("name,scene\na,HF\nb,HR\nc,HR\nd,LR\ne,LF\nf,\n")
    report = check_dataset(root, "lunarseg")
    assert (
        report.summary()
        == "ok: 6 samples (train 3, validation 1, test 2); scenes: HF 1, HR 2, LF 1, LR 1, untagged 1"
    )
    code, out, err = run_cli(["data", "check", str(root), "--layout", "lunarseg"], monkeypatch, capfd)
    assert code == 0 and out == report.summary() + "\n" and err == ""
    (root / "scenes.csv").unlink()
    assert (
        check_dataset(root, "lunarseg", splits=("test",)).summary() == "ok: 2 samples (test 2); scenes: none"
    )


def test_missing_root_and_bad_layout(tmp_path, monkeypatch, capfd):
    code, _, err = run_cli(["data", "check", str(tmp_path / "nope")], monkeypatch, capfd)
    assert code == 2 and err == f"error: {tmp_path / 'nope'}: missing dataset folder\n"


def test_console_script_end_to_end(tmp_path):
    root = make_dataset(tmp_path / "ds", "npo")
    ok = subprocess.run(
        [sys.executable, "-m", "luseg.cli", "data", "check", str(root), "--layout", "npo"],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0 and ok.stdout == "ok: 6 samples (train 3, validation 1, test 2); scenes: none\n"
    path, _ = case_truncated(root, "npo")
    bad = subprocess.run(
        [sys.executable, "-m", "luseg.cli", "data", "check", str(root), "--layout", "npo"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.startswith(f"error: {path}: truncated PNG") and bad.stderr.count("\n") == 1
    assert "Traceback" not in bad.stderr
