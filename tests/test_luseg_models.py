"""The LuSeg networks (luseg/models/luseg.py): structure at ResNet-152, small-size training behaviour,
the contrastive partner switch, the frozen teacher, and a tiny overfit."""

from __future__ import annotations

import pytest
import torch
from conftest import overfit, synthetic_frames
from torch.utils.flop_counter import FlopCounterMode

from luseg.errors import LusegError
from luseg.models import build_model
from luseg.nn.blocks import UpBlock

# parameter counts of the reference networks at ResNet-152
UPBLOCKS = {5: 45_105_664, 4: 11_280_640, 3: 2_822_272, 2: 706_624, 1: 161_446}
RGB_ENCODER, DEPTH_ENCODER, SKIP_CONV = 58_143_808, 58_137_536, 73_856
RELEASED_KEYS = 2346  # keys of the released LunarSeg_final.pth
SPEC_PREFIXES = {
    *(
        f"encoder_{m}_{p}"
        for m in ("rgb", "depth")
        for p in ("conv1", "bn1", "layer1", "layer2", "layer3", "layer4")
    ),
    "skip_tranform_rgb",
    "skip_tranform_depth",
    *(f"deconv{i}_rgb" for i in range(1, 6)),
    *(f"decoder_cat{i}" for i in range(1, 5)),
    *(f"decoder_bn{i}" for i in range(1, 5)),
}


def params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def by_prefix(model: torch.nn.Module, prefix: str) -> int:
    return sum(params(c) for n, c in model.named_children() if n.startswith(prefix))


def batch(b: int = 2, h: int = 64, w: int = 64, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    label = torch.randint(0, 3, (b, h, w), generator=g)
    label[:, :4, :4] = 255  # ignored pixels are part of every real batch
    return {
        "rgb": torch.rand(b, 3, h, w, generator=g),
        "depth": torch.rand(b, 1, h, w, generator=g),
        "label": label,
    }


@pytest.fixture(scope="module")
def teacher18(tmp_path_factory) -> str:
    """A Stage I (luseg_rgb, ResNet-18) checkpoint file, as the trainer writes for Stage II."""
    torch.manual_seed(1)
    path = tmp_path_factory.mktemp("stage1") / "best.pt"
    torch.save(build_model({"name": "luseg_rgb", "encoder_depth": 18}).state_dict(), path)
    return str(path)


# --- structure at the paper settings (meta device: shapes only) -------------------------------------


def test_stage2_structure_matches_the_reference_at_resnet152():
    with torch.device("meta"):
        model = build_model({"name": "luseg"})
    assert by_prefix(model, "encoder_rgb_") == RGB_ENCODER
    assert by_prefix(model, "encoder_depth_") == DEPTH_ENCODER
    for stage, count in UPBLOCKS.items():
        assert params(getattr(model, f"deconv{stage}_rgb")) == count, stage
    assert params(model.skip_tranform_rgb) == params(model.skip_tranform_depth) == SKIP_CONV
    cat1 = params(model.decoder_cat1) + params(model.decoder_bn1)
    cat2 = params(model.decoder_cat2) + params(model.decoder_bn2)
    assert cat1 == 3072 * 1024 * 9 + 1024 + 2 * 1024 and round(cat1 / 1e6, 1) == 28.3
    assert cat2 == 1536 * 512 * 9 + 512 + 2 * 512 and round(cat2 / 1e6, 1) == 7.1
    assert {n for n, c in model.named_children() if params(c)} == SPEC_PREFIXES
    # The released checkpoint also holds the unused depth decoder (5 up-blocks) and RGF fusion3/2/1,
    # which are not built here: used keys + those = the released key count.
    with torch.device("meta"):
        unused = 5 * len(UpBlock(128, 64).state_dict())
        inconseg = build_model({"name": "inconseg"})
    unused += sum(len(getattr(inconseg, f"fusion{i}").state_dict()) for i in (1, 2, 3))
    assert len(model.state_dict()) + unused == RELEASED_KEYS


def test_stage1_and_depth_structures_at_resnet152():
    with torch.device("meta"):
        rgb = build_model({"name": "luseg_rgb"})
        depth = build_model({"name": "luseg_depth"})
    assert by_prefix(rgb, "encoder_rgb_") == RGB_ENCODER and by_prefix(rgb, "encoder_depth") == 0
    assert by_prefix(depth, "encoder_depth_") == DEPTH_ENCODER and by_prefix(depth, "encoder_rgb") == 0
    assert params(rgb.decoder_cat1) == 2048 * 1024 * 9 + 1024  # concat[D5, S4_rgb] → 1024
    assert params(rgb.decoder_cat4) == 256 * 128 * 9 + 128
    for stage, count in UPBLOCKS.items():
        assert params(getattr(rgb, f"deconv{stage}_rgb")) == count
        assert params(getattr(depth, f"deconv{stage}_depth")) == count


def gmacs(name: str, h: int, w: int, training: bool = False, **kw) -> tuple[float, dict]:
    with torch.device("meta"):
        model = build_model({"name": name, **kw}).train(training)
        b = batch(2 if training else 1, h, w)
    counter = FlopCounterMode(display=False)
    with counter:
        out = model(b)
    return counter.get_total_flops() / 2e9 / (2 if training else 1), {
        k: tuple(v.shape) for k, v in out.items()
    }


@pytest.mark.parametrize(
    ("name", "h", "w", "spec"),
    [
        ("luseg", 480, 640, 352.6),
        ("luseg", 288, 512, 169.2),
        ("luseg_rgb", 480, 640, 231.6),
        ("luseg_rgb", 288, 512, 111.2),
    ],
)
def test_compute_matches_the_spec(name, h, w, spec):
    macs, shapes = gmacs(name, h, w)
    assert round(macs, 1) == spec  # the reference's GMACs (conv/deconv/linear MACs)
    assert shapes["logits"] == (1, 3, h, w)
    assert shapes["feat_rgb"] == (1, 2048 * (h // 32) * (w // 32))  # 614,400 at 480×640


# --- behaviour at small sizes --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "depth"),
    [(n, d) for n in ("luseg_rgb", "luseg_depth", "luseg") for d in (18, 34)]
    # ResNet-50 has the bottleneck widths of 101/152 (those two differ only in block counts)
    + [pytest.param("luseg", 50, marks=pytest.mark.slow)],
)
def test_forward_loss_backward(name, depth, teacher18, tmp_path):
    torch.manual_seed(0)
    cfg = {"name": name, "encoder_depth": depth}
    if name == "luseg":
        if depth == 18:
            cfg["teacher_checkpoint"] = teacher18
        else:  # a teacher of the same depth
            path = tmp_path / "teacher.pt"
            torch.save(build_model({"name": "luseg_rgb", "encoder_depth": depth}).state_dict(), path)
            cfg["teacher_checkpoint"] = str(path)
    model = build_model(cfg)
    b = batch(h=64, w=96)
    out = model(b)
    assert out["logits"].shape == (2, 3, 64, 96)
    assert out["logits"].min() >= 0  # reference head: BN + ReLU
    losses = model.loss(out, b)
    assert set(losses) == ({"total", "lovasz", "contrastive"} if name == "luseg" else {"total", "lovasz"})
    assert all(torch.isfinite(v) for v in losses.values())
    losses["total"].backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    if name == "luseg":  # N = 2: NT-Xent lies in [ln(1+e^-2), ln(1+e^2)]
        assert 0.126 < losses["contrastive"].item() < 2.128


def test_logits_bn_relu_switch():
    model = build_model({"name": "luseg_rgb", "encoder_depth": 18, "logits_bn_relu": False})
    assert model.deconv1_rgb.transbn is None and model.deconv2_rgb.transbn is not None
    assert model(batch())["logits"].min() < 0


@pytest.mark.parametrize(
    ("source", "reached", "untouched"),
    [("depth", "encoder_depth_", "encoder_rgb_"), ("rgb", "encoder_rgb_", "encoder_depth_")],
)
def test_contrastive_gradient_reaches_only_the_chosen_encoder(source, reached, untouched, teacher18):
    torch.manual_seed(0)
    model = build_model(
        {"name": "luseg", "encoder_depth": 18, "contrast_source": source, "teacher_checkpoint": teacher18}
    )
    b = batch()
    model.loss(model(b), b)["contrastive"].backward()

    def grad_norm(prefix: str) -> float:
        return sum(
            float(p.grad.abs().sum())
            for n, p in model.named_parameters()
            if n.startswith(prefix) and p.grad is not None
        )

    assert grad_norm(reached) > 0
    assert grad_norm(untouched) == 0
    assert grad_norm("deconv") == grad_norm("decoder_") == 0  # the decoder is not part of the CDFM term
    assert all(p.grad is None for p in model.teacher.parameters())


def test_teacher_is_frozen_and_outside_the_module(teacher18):
    torch.manual_seed(0)
    model = build_model({"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": teacher18})
    plain = build_model({"name": "luseg", "encoder_depth": 18, "contrastive_weight": 0.0})
    teacher = model.teacher
    assert teacher is not None and all(not p.requires_grad for p in teacher.parameters())
    assert list(model.state_dict()) == list(plain.state_dict())  # no teacher keys in the saved weights
    assert params(model) == params(plain)
    assert not any(p is q for p in model.parameters() for q in teacher.parameters())
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    saved = torch.load(teacher18, weights_only=True)
    assert all(torch.equal(before[k], saved[k]) for k in saved)

    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9, weight_decay=5e-4)
    for step in range(3):
        model.train()
        assert not teacher.training  # .train() on the parent keeps the teacher in eval mode
        b = batch(seed=step)
        out = model(b)
        assert not out["feat_teacher"].requires_grad
        loss = model.loss(out, b)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
    after = teacher.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # weights and BN running statistics
    assert not torch.equal(
        model.state_dict()["encoder_depth_bn1.running_mean"],
        plain.state_dict()["encoder_depth_bn1.running_mean"],
    )

    model.to(torch.float64)  # the teacher moves with the module (`_apply`)
    assert next(teacher.parameters()).dtype == torch.float64


def test_eval_forward_is_the_same_graph_for_any_lambda(teacher18):
    torch.manual_seed(0)
    with_cdfm = build_model({"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": teacher18})
    torch.manual_seed(0)
    without = build_model({"name": "luseg", "encoder_depth": 18, "contrastive_weight": 0.0})
    b = batch()
    with_cdfm.eval()
    without.eval()
    with torch.no_grad():
        a, c = with_cdfm(b), without(b)
    assert set(a) == set(c) == {"logits", "feat_rgb", "feat_depth"}
    torch.testing.assert_close(a["logits"], c["logits"])
    loss = with_cdfm.loss(a, b)
    assert loss["contrastive"].item() == 0 and loss["total"] == loss["lovasz"]
    # CDFM adds no inference cost: equal compute in eval; the teacher only runs in training.
    counts = []
    for model in (with_cdfm, without):
        counter = FlopCounterMode(display=False)
        with counter, torch.no_grad():
            model(b)
        counts.append(counter.get_total_flops())
    assert counts[0] == counts[1]
    with_cdfm.train()
    counter = FlopCounterMode(display=False)
    with counter:
        with_cdfm(b)
    assert counter.get_total_flops() > counts[0]


def test_lambda_zero_trains_without_a_teacher():
    model = build_model({"name": "luseg", "encoder_depth": 18, "contrastive_weight": 0.0}).train()
    b = batch()
    out = model(b)
    assert "feat_teacher" not in out
    loss = model.loss(out, b)
    assert loss["contrastive"].item() == 0
    loss["total"].backward()


def test_missing_teacher_is_a_clear_error_only_in_training():
    model = build_model({"name": "luseg", "encoder_depth": 18})  # building is fine (params, inference)
    model.eval()
    assert model(batch())["logits"].shape == (2, 3, 64, 64)
    model.train()
    with pytest.raises(LusegError, match="needs a Stage I teacher: pass teacher_checkpoint"):
        model(batch())


def test_stage2_rgb_init_from_stage1(teacher18):
    saved = torch.load(teacher18, weights_only=True)
    stage1 = build_model(
        {"name": "luseg", "encoder_depth": 18, "stage2_rgb_init": "stage1", "teacher_checkpoint": teacher18}
    )
    imagenet = build_model({"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": teacher18})
    key = "encoder_rgb_layer3.0.conv1.weight"
    assert torch.equal(stage1.state_dict()[key], saved[key])
    assert not torch.equal(imagenet.state_dict()[key], saved[key])
    assert not torch.equal(stage1.state_dict()["deconv5_rgb.conv1.weight"], saved["deconv5_rgb.conv1.weight"])
    assert stage1.pretrained_from["encoder_rgb"].startswith("stage1:")


def test_teacher_checkpoint_formats_and_errors(teacher18, tmp_path):
    wrapped = tmp_path / "last.pt"
    torch.save({"model": torch.load(teacher18, weights_only=True), "epoch": 3}, wrapped)
    model = build_model({"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": str(wrapped)})
    assert model.teacher is not None
    with pytest.raises(LusegError, match=r"does not match the Stage I network luseg_rgb \(ResNet-34"):
        build_model({"name": "luseg", "encoder_depth": 34, "teacher_checkpoint": teacher18})
    with pytest.raises(LusegError, match="not found"):
        build_model({"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": str(tmp_path / "none.pt")})
    with pytest.raises(LusegError, match="contrast_source"):
        build_model({"name": "luseg", "encoder_depth": 18, "contrast_source": "thermal"})


def test_input_size_and_batch_errors():
    model = build_model({"name": "luseg_rgb", "encoder_depth": 18})
    with pytest.raises(LusegError, match=r"multiples of 32.*got 60×64"):
        model(batch(h=60))
    with pytest.raises(LusegError, match="batch size must be at least 2"):
        model.train()(batch(b=1))
    model.eval()(batch(b=1))  # inference at batch 1 is fine


# --- a tiny overfit ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_stage2_overfits_a_dozen_frames(teacher18):
    torch.manual_seed(0)
    data = synthetic_frames()
    model = build_model({"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": teacher18})
    # chance (uniform guess) ≈ 0.06 obstacle mIoU; all-background = 0
    assert overfit(model, data, steps=50, lr=1e-3) > 0.75


def test_reference_checkpoint_layout_loads(tmp_path):
    """A file in the released LunarSeg_final.pth layout (LuSeg_S keys, incl. the unused depth decoder and
    fusion modules) loads through luseg's registered reference filter: used keys one to one, the unused
    ones skipped."""
    from luseg.models.registry import model_info
    from luseg.nn.weights import load_weights

    torch.manual_seed(3)
    source = build_model({"name": "luseg", "encoder_depth": 18}).state_dict()
    inconseg = build_model({"name": "inconseg", "encoder_depth": 18}).state_dict()
    extra = {
        k: v
        for k, v in inconseg.items()
        if k.startswith("fusion") or (k.startswith("deconv") and "_depth" in k)
    }
    path = tmp_path / "LunarSeg_final.pth"
    torch.save({**source, **extra}, path)
    torch.manual_seed(4)
    model = build_model({"name": "luseg", "encoder_depth": 18})
    reference = model_info("luseg").reference
    options = {"file": "reference LuSeg checkpoint", "target": "luseg", "filter_fn": reference.filter}
    state = load_weights(model, path, **options)
    skipped = reference.skipped(state, list(model.state_dict()))
    assert sorted(skipped) == sorted(extra) and len(skipped) == 5 * 43 + 24
    assert all(torch.equal(v, source[k]) for k, v in model.state_dict().items())
    torch.save({k: v for k, v in source.items() if not k.startswith("decoder_cat1")}, path)
    with pytest.raises(LusegError, match=r"does not match luseg \(missing \['decoder_cat1"):
        load_weights(model, path, **options)
