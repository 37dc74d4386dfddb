"""luseg.nn.weights: reading state_dict files, the one exact loader and its mismatch report (one line)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from luseg.errors import LusegError
from luseg.nn.weights import load_state, load_weights, read_state_dict


def test_read_unwraps_checkpoints_and_ddp_prefixes(tmp_path):
    net = nn.Linear(3, 2)
    plain = net.state_dict()
    for i, obj in enumerate(
        [
            plain,
            {"model": plain, "epoch": 3},
            {"state_dict": {f"module.{k}": v for k, v in plain.items()}},
            {"model_state_dict": plain},
        ]
    ):
        torch.save(obj, tmp_path / f"{i}.pt")
        state = read_state_dict(tmp_path / f"{i}.pt", "test weights")
        assert state.keys() == plain.keys() and all(torch.equal(state[k], plain[k]) for k in plain)


def test_bad_files_are_one_line_errors(tmp_path):
    with pytest.raises(LusegError, match="test weights not found"):
        read_state_dict(tmp_path / "nope.pt", "test weights")
    (tmp_path / "torn.pt").write_bytes(b"\x80\x02 not a checkpoint")
    with pytest.raises(LusegError, match="cannot read test weights"):
        read_state_dict(tmp_path / "torn.pt", "test weights")
    torch.save({"w": torch.ones(1), "note": "text"}, tmp_path / "mixed.pt")
    with pytest.raises(LusegError, match="not a state_dict of tensors"):
        read_state_dict(tmp_path / "mixed.pt", "test weights")


def test_load_state_names_the_first_mismatch(tmp_path):
    net = nn.Linear(3, 2)
    good = {k: torch.zeros_like(v) for k, v in net.state_dict().items()}
    load_state(net, good, tmp_path / "w.pt", "the toy")
    assert net.weight.abs().sum() == 0
    with pytest.raises(LusegError, match=r"does not match the toy \(missing \['bias'\]\)"):
        load_state(net, {"weight": good["weight"]}, "w.pt", "the toy")
    with pytest.raises(LusegError, match=r"unexpected \['extra'\]"):
        load_state(net, {**good, "extra": torch.ones(1)}, "w.pt", "the toy")
    with pytest.raises(LusegError, match=r"shape \['weight \[3, 3\] \(here \[2, 3\]\)'\]"):
        load_state(net, {**good, "weight": torch.zeros(3, 3)}, "w.pt", "the toy")


def test_load_weights_passes_the_file_through_the_filter(tmp_path):
    """The filter sees the file's state_dict and the model; the mismatch check is on what it returns."""
    net = nn.Linear(3, 2)
    torch.save({f"old.{k}": torch.ones_like(v) for k, v in net.state_dict().items()}, tmp_path / "w.pt")

    def rename(state, model):
        assert model is net
        return {k.removeprefix("old."): v for k, v in state.items()}

    state = load_weights(net, tmp_path / "w.pt", file="toy weights", target="the toy", filter_fn=rename)
    assert set(state) == {"old.weight", "old.bias"} and bool((net.weight == 1).all())
    with pytest.raises(LusegError, match=r"w.pt: does not match the toy \(missing \['weight'"):
        load_weights(net, tmp_path / "w.pt", file="toy weights", target="the toy")
