"""The example fusion variant: an untrained gate is the paper's sum, and the gate trains."""

import torch

from luseg.config import resolve
from luseg.models import build_model


def build(name: str) -> torch.nn.Module:
    torch.manual_seed(0)  # the gate is built after every LuSeg module, so both draw the same weights
    return build_model(resolve(name, "smoke")["model"]).eval()


def batch() -> dict:
    g = torch.Generator().manual_seed(1)
    return {"rgb": torch.rand(2, 3, 64, 64, generator=g), "depth": torch.rand(2, 1, 64, 64, generator=g)}


def test_untrained_gate_equals_the_sum_then_learns():
    plain, gated = build("luseg"), build("luseg_gated")
    x = batch()
    with torch.no_grad():
        assert torch.equal(plain(x)["logits"], gated(x)["logits"])
    gated.contrastive_weight = 0.0  # no teacher needed for this check
    gated.train()
    out = gated(x)
    out["logits"].mean().backward()
    assert gated.bottleneck_gate.weight.grad.abs().sum() > 0
