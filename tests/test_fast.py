"""The fast inference path (luseg.inference.fast / fold / trace): BatchNorm folding,
dtype/format, graphs, parity (luseg.benchmark.parity)."""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import pytest
import torch
from torch import nn

from luseg.benchmark.parity import parity
from luseg.benchmark.synthetic import calibrate_batchnorm, random_batch
from luseg.config import resolve
from luseg.errors import LusegError
from luseg.inference.fast import fast_inference, make_fast
from luseg.inference.fold import count_norms, find_fold_pairs, fold_into
from luseg.inference.trace import inference_graph
from luseg.models import build_model, list_models

CPU = torch.device("cpu")
MODELS = ("luseg", "luseg_rgb", "luseg_depth", "inconseg", "potcrackseg", "clft")


def smoke_model(name: str, **overrides) -> nn.Module:
    """`name` at its smoke profile (small backbone), random weights, BatchNorm statistics from random input."""
    torch.manual_seed(0)
    model = build_model(resolve(name, "smoke", overrides=overrides)["model"])
    calibrate_batchnorm(model, [random_batch((64, 64), 2, CPU, seed=s) for s in (1, 2)])
    return model


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


def test_every_registered_model_is_covered():
    assert set(MODELS) <= set(list_models())


@pytest.mark.parametrize("name", MODELS)
def test_batchnorm_folding_is_exact_in_fp32(name):
    model = smoke_model(name)
    batch = random_batch((64, 96), 2, CPU, seed=3)
    with torch.no_grad():
        ref = model(batch)["logits"]
    fast = make_fast(model, batch, dtype="fp32", channels_last=False)
    out = fast(batch)["logits"]
    rep = fast.report
    assert rep.folded == count_norms(model)  # every BatchNorm of these networks follows a conv/linear
    assert rep.norms_left == 0 and count_norms(fast.net) == 0
    assert rep.fold_rel_err is not None and rep.fold_rel_err < 1e-10  # checked in float64
    assert rel_err(out, ref) < 1e-4
    assert count_norms(model) == rep.folded  # the original model is untouched
    if name != "clft":  # CLFT has no BatchNorm (ViT + conv head)
        assert rep.folded > 0


def test_fast_output_shape_dtype_and_bf16_agreement():
    """Random networks have many near-ties between classes (on this one ~24 % of pixels have a top-2 gap
    under 1 % of the logit range), so bf16 cannot agree with fp32 everywhere: measured 96.9 % of pixels,
    as bf16 autocast (97.1 %). Where fp32 has a clear winner (gap > 5 % of the range) they agree."""
    model = smoke_model("luseg")
    batch = random_batch((64, 96), 2, CPU, seed=4)
    with torch.no_grad():
        ref = model(batch)["logits"]
        with torch.autocast("cpu", dtype=torch.bfloat16):
            autocast = model(batch)["logits"].float()
    fast = make_fast(model, batch, dtype="bf16", channels_last=True)
    out = fast(batch)["logits"]
    assert out.shape == (2, 3, 64, 96) and out.dtype == torch.float32 and out.is_contiguous()
    assert fast.report.dtype == "bfloat16" and fast.report.channels_last
    assert next(fast.net.parameters()).dtype == torch.bfloat16
    assert 1e-4 < rel_err(out, ref) < 0.1  # really bf16 (not silently fp32), and close (measured 0.058)

    agree = out.argmax(1) == ref.argmax(1)
    agree_autocast = (autocast.argmax(1) == ref.argmax(1)).float().mean().item()
    assert agree.float().mean().item() >= min(0.99, agree_autocast - 0.01)
    top2 = ref.topk(2, dim=1).values
    clear = (top2[:, 0] - top2[:, 1]) > 0.05 * ref.abs().max()
    assert clear.float().mean() > 0.5 and agree[clear].float().mean().item() >= 0.999


def test_auto_memory_format_times_both():
    model = smoke_model("potcrackseg")
    batch = random_batch((64, 64), 1, CPU)
    fast = make_fast(model, batch, dtype="fp32")
    ms = fast.report.format_ms
    assert set(ms) == {"channels_last", "nchw"} and all(v > 0 for v in ms.values())
    assert fast.channels_last == (ms["channels_last"] <= ms["nchw"])
    with pytest.raises(LusegError, match="channels_last"):
        make_fast(model, batch, channels_last="yes")


# --- the fold rules on hand-made networks -------------------------------------------------------------


class Net(nn.Module):
    """conv→bn (foldable), conv→bn with the conv output also read elsewhere, a conv called twice,
    ConvTranspose→bn, Linear→BatchNorm1d, Linear→BatchNorm1d over a 3-D input (not foldable), and a
    conv→bn whose conv output is also returned (not foldable)."""

    def __init__(self) -> None:
        super().__init__()
        self.a, self.bn_a = nn.Conv2d(3, 8, 3, padding=1, bias=False), nn.BatchNorm2d(8)
        self.b, self.bn_b = nn.Conv2d(8, 8, 1), nn.BatchNorm2d(8)
        self.c, self.bn_c = nn.Conv2d(8, 8, 1), nn.BatchNorm2d(8)
        self.t, self.bn_t = nn.ConvTranspose2d(8, 4, 2, stride=2, bias=False), nn.BatchNorm2d(4)
        self.fc, self.bn_fc = nn.Linear(4, 6), nn.BatchNorm1d(6)
        self.fc3, self.bn_fc3 = nn.Linear(5, 5), nn.BatchNorm1d(4)
        self.d, self.bn_d = nn.Conv2d(4, 4, 1), nn.BatchNorm2d(4)
        self.head = nn.Conv2d(4, 3, 1)

    def forward(self, batch):
        x = torch.relu(self.bn_a(self.a(batch["rgb"])))
        y = self.b(x)
        x = self.bn_b(y) + y  # y is read twice: bn_b must not be folded
        x = self.bn_c(self.c(self.c(x)))  # c runs twice: not folded
        x = torch.relu(self.bn_t(self.t(x)))
        s = self.bn_fc(self.fc(x.mean((2, 3))))  # [B, 6]
        tokens = self.bn_fc3(
            self.fc3(x.flatten(2)[:, :, :5])
        )  # [B, 4, 5]: BatchNorm1d over dim 1 ≠ Linear's dim
        feat = self.d(x)
        x = x + self.bn_d(feat)
        logits = self.head(x) + s[:, :3, None, None] + tokens.mean() * 0
        return {"logits": logits, "feat": feat}


def test_fold_rules_and_exactness_on_a_handmade_net():
    torch.manual_seed(0)
    net = Net()
    calibrate_batchnorm(net, [random_batch((16, 16), 4, CPU, seed=s) for s in (1, 2)])
    batch = random_batch((16, 16), 3, CPU, seed=5)
    pairs = find_fold_pairs(net.eval(), batch)
    assert sorted(pairs) == [("a", "bn_a"), ("fc", "bn_fc"), ("t", "bn_t")]
    with torch.no_grad():
        ref = net(batch)["logits"]
    fast = make_fast(net, batch, dtype="fp32", channels_last=False)
    assert fast.report.folded == 3 and fast.report.norms_left == 4
    assert isinstance(fast.net.bn_a, nn.Identity) and isinstance(fast.net.bn_b, nn.BatchNorm2d)
    assert rel_err(fast(batch)["logits"], ref) < 1e-5


@pytest.mark.parametrize(
    "layer, bn, shape",
    [
        (nn.Conv2d(4, 6, 3, padding=1, groups=2), nn.BatchNorm2d(6), (2, 4, 5, 5)),
        (nn.ConvTranspose2d(4, 6, 2, stride=2), nn.BatchNorm2d(6), (2, 4, 5, 5)),
        (nn.Linear(4, 6), nn.BatchNorm1d(6), (3, 4)),
    ],
)
def test_fold_into_is_exact_in_float64(layer, bn, shape):
    torch.manual_seed(1)
    layer, bn = layer.double(), bn.double()
    with torch.no_grad():  # non-trivial statistics and affine parameters
        bn.running_mean.uniform_(-1, 1)
        bn.running_var.uniform_(0.5, 2)
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-1, 1)
    bn.eval()
    x = torch.randn(shape, dtype=torch.float64)
    with torch.no_grad():
        ref = bn(layer(x))
        fold_into(layer, bn)
        out = layer(x)
    assert torch.allclose(out, ref, rtol=0, atol=1e-12)


def test_a_fold_that_fails_its_check_is_undone(monkeypatch):
    torch.manual_seed(0)
    net = Net()
    calibrate_batchnorm(net, [random_batch((16, 16), 4, CPU, seed=s) for s in (1, 2)])
    batch = random_batch((16, 16), 2, CPU, seed=6)
    with torch.no_grad():
        ref = net.eval()(batch)["logits"]

    real = fold_into

    def wrong_fold(layer, bn):
        real(layer, bn)
        with torch.no_grad():
            layer.bias.add_(1.0)  # a bug in the fold

    monkeypatch.setattr("luseg.inference.fold.fold_into", wrong_fold)
    with pytest.warns(UserWarning, match="rewrites undone"):
        fast = make_fast(net, batch, dtype="fp32", channels_last=False)
    assert fast.report.folded == 0 and fast.report.norms_left == 7
    assert rel_err(fast(batch)["logits"], ref) < 1e-6


def test_inference_forms_are_swapped_in_checked_and_switchable():
    model = smoke_model("potcrackseg")
    batch = random_batch((64, 96), 2, CPU, seed=7)
    with torch.no_grad():
        ref = model(batch)["logits"]
    fast = make_fast(model, batch, dtype="fp32", channels_last=False)
    assert fast.report.inference_forms == ["decode_head"]
    assert type(fast.net.decode_head).__name__ == "FusedDecoderHead"
    assert type(model.decode_head).__name__ == "DecoderHead"  # the original is untouched
    assert fast.report.fold_rel_err < 1e-10 and rel_err(fast(batch)["logits"], ref) < 1e-4
    plain = make_fast(model, batch, dtype="fp32", channels_last=False, inference_forms=False)
    assert plain.report.inference_forms == [] and type(plain.net.decode_head).__name__ == "DecoderHead"


class WrongForm(nn.Module):
    """A module whose offered inference form computes something else: make_fast must refuse it."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 3, 1)

    def inference_form(self) -> nn.Module:
        wrong = copy.deepcopy(self.conv)
        with torch.no_grad():
            wrong.bias.add_(1.0)
        return wrong

    def forward(self, x):
        return self.conv(x)


def test_a_wrong_inference_form_is_undone():
    class Wrapper(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.body = WrongForm()

        def forward(self, batch):
            return {"logits": self.body(batch["rgb"])}

    torch.manual_seed(0)
    net = Wrapper().eval()
    batch = random_batch((16, 16), 2, CPU, seed=8)
    with torch.no_grad():
        ref = net(batch)["logits"]
    with pytest.warns(UserWarning, match="rewrites undone"):
        fast = make_fast(net, batch, dtype="fp32", channels_last=False)
    assert fast.report.inference_forms == [] and isinstance(fast.net.body, WrongForm)
    assert rel_err(fast(batch)["logits"], ref) < 1e-6


# --- Stage II with and without CDFM: one inference graph -------------------------------------------------


def test_cdfm_does_not_change_the_inference_graph(tmp_path):
    torch.manual_seed(2)
    teacher = tmp_path / "stage1.pt"
    torch.save(build_model(resolve("luseg_rgb", "smoke")["model"]).state_dict(), teacher)
    with_cdfm = smoke_model(
        "luseg", **{"model.contrastive_weight": 1.0, "model.teacher_checkpoint": str(teacher)}
    )
    without = smoke_model("luseg", **{"model.contrastive_weight": 0.0})
    assert with_cdfm.teacher is not None and without.teacher is None
    batch = random_batch((64, 64), 1, CPU, seed=7)
    graph = inference_graph(with_cdfm, batch)
    assert graph == inference_graph(without, batch)
    assert any("conv2d" in call for call in graph) and len(graph) > 100
    assert graph != inference_graph(smoke_model("luseg_rgb"), batch)  # the comparison can fail
    fast = make_fast(with_cdfm, batch, dtype="fp32", channels_last=False)
    assert fast.report.dropped == ["_teacher"] and fast.net.teacher is None
    assert with_cdfm.teacher is not None  # the original keeps it


# --- parity and the lazy wrapper --------------------------------------------------------------------------


def test_cdfm_latency_script_times_identical_graphs():
    """experiments/cdfm_latency.py (the interleaved λ = 1 vs λ = 0 measurement) at the smoke size."""
    path = Path(__file__).parents[1] / "experiments" / "cdfm_latency.py"
    spec = importlib.util.spec_from_file_location("cdfm_latency", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = script.main(["--profile", "smoke", "--runs", "3"])
    assert len(out) == 3 and len({r["graph_sha"] for r in out.values()}) == 1
    assert all(0 < r["min_ms"] <= r["median_ms"] <= r["max_ms"] for r in out.values())


def test_parity_counts_agreement_and_miou():
    label = torch.zeros(1, 4, 4, dtype=torch.long)
    label[0, :2] = 1  # top half negative, bottom half background; one pixel ignored
    label[0, 3, 3] = 255
    good = torch.zeros(1, 3, 4, 4)
    good[0, 1, :2] = 1.0
    good[0, 0, 2:] = 1.0
    bad = good.clone()
    bad[0, :, 0, 0] = torch.tensor([1.0, 0.0, 0.0])  # one labelled pixel flips to background
    batch = {"rgb": torch.zeros(1, 3, 4, 4), "label": label}
    res = parity(lambda b: {"logits": good}, lambda b: {"logits": bad}, [batch, batch])
    assert res["pixels"] == 32 and res["same_class"] == pytest.approx(30 / 32)
    assert res["same_class_labelled"] == pytest.approx(28 / 30)
    assert res["miou_reference"] == pytest.approx(1.0)  # negative IoU 1; positive absent -> left out
    assert res["miou_fast"] == pytest.approx(7 / 8)  # negative: TP 7 of 8
    assert res["miou_delta"] == pytest.approx(-12.5)
    with pytest.raises(LusegError, match="no batches"):
        parity(lambda b: b, lambda b: b, [])


def test_fast_inference_builds_on_first_batch():
    model = smoke_model("luseg_rgb")
    infer = fast_inference(model, dtype="fp32", channels_last=False)
    batch = random_batch((64, 64), 2, CPU, seed=8)
    with torch.no_grad():
        ref = model(batch)["logits"]
    assert rel_err(infer(batch), ref) < 1e-4
    assert rel_err(infer(batch), ref) < 1e-4  # built once, reused
