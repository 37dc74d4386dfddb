"""luseg.inference.precision: the one precision table, its one-line errors and the forms it prepares."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from luseg.errors import LusegError
from luseg.evaluation.evaluate import PRECISIONS as EVALUATE_CHOICES
from luseg.evaluation.evaluate import prepare_for_inference
from luseg.inference.precision import autocast, lookup, names, prepared

CPU = torch.device("cpu")


class Tiny(nn.Module):
    """conv + BatchNorm, taking and returning the batch dicts of the model contract (luseg.models)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv, self.bn = nn.Conv2d(3, 3, 1), nn.BatchNorm2d(3)

    def forward(self, batch):
        return {"logits": self.bn(self.conv(batch["rgb"]))}


def test_each_use_offers_the_names_it_always_did():
    assert names("bench") == (
        "fp32", "fp32_cl", "tf32", "bf16", "fast_fp32", "fast", "fast_compile", "cuda_graphs",
        "onnxruntime", "onnxruntime_int8",  # what a deployment runs (CPU only)
        "int8_reference",  # the VNNI int8 model's answers on any CPU (--parity only)
    )  # fmt: skip
    assert names("bench", device="cpu")[-3:] == ("onnxruntime", "onnxruntime_int8", "int8_reference")
    assert "onnxruntime" not in names("bench", device="cuda")
    assert names("evaluate") == EVALUATE_CHOICES == ("fp32", "bf16", "fp16", "fast", "fast_compile")
    assert names("train") == ("fp32", "bf16", "amp")
    assert names("train", device="cpu") == ("fp32", "bf16")
    assert lookup("amp").grad_scaler and lookup("amp").autocast == lookup("fp16").autocast == torch.float16
    assert [lookup(n).fast for n in ("fast_fp32", "fast", "cuda_graphs")] == ["fp32", "auto", "auto"]


def test_errors_are_one_line_and_list_the_valid_names():
    with pytest.raises(LusegError, match=r"^train.precision 'fp16': expected one of fp32, bf16, amp$"):
        lookup("fp16", "train", key="train.precision")
    with pytest.raises(
        LusegError, match=r"^precision amp needs a CUDA device; on cpu use one of fp32, bf16$"
    ):
        lookup("amp", "train", device=CPU)
    model = Tiny()
    with pytest.raises(LusegError, match="fp16 needs a CUDA device; on cpu use one of fp32, bf16, fast"):
        prepare_for_inference(model, "fp16")
    with pytest.raises(LusegError, match="'fp32_cl': expected one of fp32, bf16, fp16"):
        prepare_for_inference(model, "fp32_cl")


def test_autocast_context_of_eager_forms():
    with autocast(CPU, "fp32"):
        assert not torch.is_autocast_enabled("cpu")
    with autocast(CPU, "bf16"):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
        assert torch.mm(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16


def test_prepared_forms_and_what_they_undo():
    torch.manual_seed(0)
    model = Tiny().eval()
    batch = {"rgb": torch.rand(2, 3, 8, 8)}
    with torch.no_grad():
        ref = model(batch)["logits"]
    with prepared("fp32_cl", model, batch, CPU) as (fn, inputs, extra):
        assert inputs["rgb"].is_contiguous(memory_format=torch.channels_last) and extra == {}
        assert model.conv.weight.is_contiguous(memory_format=torch.channels_last)
        with torch.no_grad():
            assert torch.allclose(fn(inputs)["logits"], ref, atol=1e-6)
    assert model.conv.weight.is_contiguous()  # back to NCHW
    with prepared("bf16", model, batch, CPU) as (fn, inputs, _), torch.no_grad():
        assert inputs is batch and fn(inputs)["logits"].dtype == torch.bfloat16
    with prepared("fast_fp32", model, batch, CPU) as (fn, inputs, extra):
        assert extra["fast"]["folded"] == 1 and extra["fast"]["dtype"] == "float32"
        assert torch.allclose(fn(inputs)["logits"], ref, atol=1e-5)


def test_the_config_schema_accepts_exactly_the_table_names():
    """luseg.config_schema sits below the inference layer and cannot import the table; this keeps its
    `train.precision` / `eval.precision` choices equal to it."""
    from luseg.config_schema import RULES

    assert set(RULES["train.precision"].choices) == set(names("train"))
    assert set(RULES["eval.precision"].choices) == set(names("evaluate", "train"))
