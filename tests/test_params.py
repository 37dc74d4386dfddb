"""`luseg params MODEL`: the inference network's trainable parameters, checked against the
reference implementations' per-module counts."""

from __future__ import annotations

import torch

from luseg.cli import main
from luseg.models import build_model

UPBLOCKS = 45_105_664 + 11_280_640 + 2_822_272 + 706_624 + 161_446
RGB_ENCODER, DEPTH_ENCODER, SKIP_CONV = 58_143_808, 58_137_536, 73_856


def concat_conv(cin: int, cout: int) -> int:
    """decoder_cat (conv3×3 with bias) + decoder_bn (weight and bias)."""
    return cin * cout * 9 + cout + 2 * cout


def run_params(capsys, *argv: str) -> tuple[str, int]:
    assert main(["params", *argv]) == 0
    text = capsys.readouterr().out
    last = text.strip().splitlines()[-1]
    return text, int(last.split()[-1])


def test_luseg_paper_profile_is_the_reference_structure(capsys):
    text, total = run_params(capsys, "luseg", "--profile", "paper")
    decoder_cats = (
        concat_conv(3072, 1024) + concat_conv(1536, 512) + concat_conv(768, 256) + concat_conv(384, 128)
    )
    assert total == RGB_ENCODER + DEPTH_ENCODER + UPBLOCKS + 2 * SKIP_CONV + decoder_cats == 214_112_742
    assert "deconv5_rgb" in text and "45,105,664" in text
    assert "encoder_depth" in text and "58,137,536" in text
    assert "profile paper" in text.splitlines()[-1]


def test_stage1_depth_and_inconseg_totals(capsys):
    stage1_cats = (
        concat_conv(2048, 1024) + concat_conv(1024, 512) + concat_conv(512, 256) + concat_conv(256, 128)
    )
    assert run_params(capsys, "luseg_rgb")[1] == RGB_ENCODER + UPBLOCKS + SKIP_CONV + stage1_cats
    assert run_params(capsys, "luseg_depth")[1] == DEPTH_ENCODER + UPBLOCKS + SKIP_CONV + stage1_cats
    rgf = 199_514 + 50_650 + 114
    assert run_params(capsys, "inconseg")[1] == RGB_ENCODER + DEPTH_ENCODER + 2 * (UPBLOCKS + SKIP_CONV) + rgf


def test_teacher_is_not_counted_and_overrides_apply(capsys, tmp_path):
    teacher = tmp_path / "stage1.pt"
    torch.save(build_model({"name": "luseg_rgb", "encoder_depth": 18}).state_dict(), teacher)
    _, plain = run_params(capsys, "luseg", "--profile", "smoke")
    _, with_teacher = run_params(
        capsys, "luseg", "--profile", "smoke", "--set", f"model.teacher_checkpoint={teacher}"
    )
    assert plain == with_teacher
    built = build_model({"name": "luseg", "encoder_depth": 18})
    assert plain == sum(p.numel() for p in built.parameters())
    _, deeper = run_params(capsys, "luseg", "--profile", "smoke", "--set", "model.encoder_depth=34")
    assert deeper > plain


def test_unknown_model_is_exit_code_2(capsys):
    assert main(["params", "no_such_model"]) == 2
    assert "no model config" in capsys.readouterr().err
