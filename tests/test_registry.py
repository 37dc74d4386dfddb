"""Every registered model (timm style): built from its YAML at the smoke profile, one forward and backward
on a real 2-frame simulator batch, logits at input size, a finite `total`, and a recorded parameter count
so an accidental architecture change shows up here."""

from __future__ import annotations

import pytest
import torch
from conftest import param_count, simulator_frames

from luseg.config import EXPERIMENTS, resolve
from luseg.data import LunarSeg, collate
from luseg.models import build_model, list_models
from luseg.models.registry import MODEL_PACKAGES, UNORDERED, display_rank, model_info

# Trainable parameters of the inference network at the smoke profile (teacher excluded).
SMOKE_PARAMS = {
    "clft": 2_955_363,
    "inconseg": 30_407_442,
    "luseg": 29_185_558,
    "luseg_depth": 17_013_590,
    "luseg_gated": 29_710_358,
    "luseg_rgb": 17_019_862,
    "potcrackseg": 876_271,
}


def project_models() -> list[str]:
    """Registered by the project's packages (tests register tiny models of their own)."""
    return [n for n in list_models() if model_info(n).module.startswith(MODEL_PACKAGES)]


def test_every_registered_model_has_a_yaml_and_a_recorded_count():
    assert set(project_models()) == set(SMOKE_PARAMS)
    for name in project_models():
        assert (EXPERIMENTS / "models" / f"{name}.yaml").is_file()


@pytest.mark.parametrize("name", project_models())
def test_metadata_lives_with_the_model(name):
    """Label, table order and teacher come from `register_model(...)`: every project model has a label of
    its own, a place in the table order, and a teacher that is itself a registered Stage I model."""
    info = model_info(name)
    assert info.label != name and info.order < UNORDERED
    assert display_rank(name) == (info.order, info.label)
    if info.teacher is not None:
        assert info.teacher in project_models() and model_info(info.teacher).teacher is None
        assert "teacher_checkpoint" in resolve(name, "smoke")["model"]


def test_orders_and_labels_are_unique():
    infos = [model_info(n) for n in project_models()]
    assert len({i.order for i in infos}) == len(infos) and len({i.label for i in infos}) == len(infos)


def smoke_model(name: str, tmp_path) -> torch.nn.Module:
    model_cfg = resolve(name, "smoke")["model"]
    if "teacher_checkpoint" in model_cfg:  # Stage II: a (random) Stage I teacher file, as the trainer passes
        teacher = build_model({**resolve("luseg_rgb", "smoke")["model"]})
        path = tmp_path / "teacher.pt"
        torch.save(teacher.state_dict(), path)
        model_cfg["teacher_checkpoint"] = str(path)
    torch.manual_seed(0)
    return build_model(model_cfg)


@pytest.mark.parametrize("name", project_models())
def test_forward_backward_on_simulator_frames(name, tmp_path):
    data = LunarSeg(simulator_frames(4, (64, 96)), "all")
    batch = collate([data[0], data[1]])
    model = smoke_model(name, tmp_path).train()
    outputs = model(batch)
    assert outputs["logits"].shape == (2, 3, 64, 96)
    losses = model.loss(outputs, batch)
    assert torch.isfinite(losses["total"]) and len(losses) >= 2
    losses["total"].backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)
    assert param_count(model) == SMOKE_PARAMS[name]


@pytest.mark.parametrize("name", project_models())
def test_a_batch_without_labelled_pixels_gives_a_finite_loss(name, tmp_path):
    """A crop of sky or an unlabelled frame (every pixel 255) must not stop training on a NaN loss."""
    data = LunarSeg(simulator_frames(4, (64, 96)), "all")
    batch = collate([data[0], data[1]])
    batch["label"] = torch.full_like(batch["label"], 255)
    model = smoke_model(name, tmp_path).train()
    losses = model.loss(model(batch), batch)
    assert all(torch.isfinite(v) for v in losses.values()), {k: float(v) for k, v in losses.items()}
    losses["total"].backward()
