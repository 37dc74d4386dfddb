"""Tests for luseg.losses: Lovász-Softmax against a brute-force Lovász extension, NT-Xent against a loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from luseg.losses import cross_entropy, lovasz_softmax, nt_xent
from luseg.metrics import ConfusionMatrix

IGNORE = 255


# --- brute force Lovász extension from the set definition ---------------------------------------------------
def jaccard_loss_of_mistakes(mistakes: set[int], gt: set[int]) -> float:
    """Δ_J for the set of mispredicted pixels: prediction = (gt − M) ∪ (M − gt); 1 − |∩| / |∪|."""
    predicted = (gt - mistakes) | (mistakes - gt)
    union = gt | predicted
    return 1.0 - len(gt & predicted) / len(union) if union else 0.0


def brute_lovasz_class(errors: list[float], fg: list[bool]) -> float:
    """Lovász extension of Δ_J at ``errors``: sort decreasing, sum error × increment of Δ_J(top-k)."""
    gt = {i for i, f in enumerate(fg) if f}
    order = sorted(range(len(errors)), key=lambda i: -errors[i])
    total, prev = 0.0, 0.0
    for k in range(1, len(order) + 1):
        cur = jaccard_loss_of_mistakes(set(order[:k]), gt)
        total += errors[order[k - 1]] * (cur - prev)
        prev = cur
    return total


def brute_lovasz(probs, labels, classes="present", per_image=False, ignore=IGNORE) -> float:
    probs = np.asarray(probs, dtype=np.float64)
    labels = np.asarray(labels)
    b, c = probs.shape[:2]
    p = probs.reshape(b, c, -1)
    y = labels.reshape(b, -1)
    groups = [(p[i], y[i]) for i in range(b)] if per_image else [(np.concatenate(list(p), 1), y.ravel())]
    losses = []
    for gp, gy in groups:
        keep = gy != ignore
        gp, gy = gp[:, keep], gy[keep]
        if classes == "present":
            ids = [k for k in range(c) if (gy == k).any()]
        elif classes == "all":
            ids = list(range(c))
        else:
            ids = list(classes)
        per_class = []
        for k in ids:
            fg = (gy == k).tolist()
            errors = [abs(float(f) - float(q)) for f, q in zip(fg, gp[k].tolist())]
            per_class.append(brute_lovasz_class(errors, fg) if errors else 0.0)
        losses.append(sum(per_class) / len(per_class) if per_class else 0.0)
    return sum(losses) / len(losses)


def random_case(seed, b=2, c=3, h=3, w=4, ignore_frac=0.25):
    g = torch.Generator().manual_seed(seed)
    probs = torch.randn(b, c, h, w, generator=g, dtype=torch.float64).mul(2).softmax(dim=1)
    labels = torch.randint(0, c, (b, h, w), generator=g)
    labels[torch.rand(b, h, w, generator=g) < ignore_frac] = IGNORE
    return probs, labels


# --- Lovász-Softmax ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("classes", ["present", "all", [0, 2]])
@pytest.mark.parametrize("per_image", [False, True])
def test_lovasz_matches_brute_force(seed, classes, per_image):
    probs, labels = random_case(seed)
    if seed == 1:
        labels[0][labels[0] == 2] = 1  # class 2 absent from image 0: 'present' differs per image
    got = lovasz_softmax(probs, labels, classes=classes, per_image=per_image)
    assert got.dtype == torch.float64
    assert got.item() == pytest.approx(brute_lovasz(probs, labels, classes, per_image), abs=1e-10)


def test_present_and_all_differ_when_a_class_is_absent():
    probs, labels = random_case(4, ignore_frac=0.0)
    labels[labels == 2] = 0
    present = lovasz_softmax(probs, labels, classes="present").item()
    every = lovasz_softmax(probs, labels, classes="all").item()
    assert present == pytest.approx(brute_lovasz(probs, labels, "present"), abs=1e-10)
    assert every == pytest.approx(brute_lovasz(probs, labels, "all"), abs=1e-10)
    assert present != pytest.approx(every, abs=1e-6)
    # With class 2 absent, 'present' averages exactly the classes 0 and 1.
    assert present == pytest.approx(lovasz_softmax(probs, labels, classes=[0, 1]).item(), abs=1e-12)


def test_ignored_pixels_are_dropped():
    probs, labels = random_case(5, b=2, h=4, w=5, ignore_frac=0.4)
    valid = labels != IGNORE
    # Batch mode equals the loss on the filtered pixel set, flattened into one "image".
    flat_p = probs.permute(1, 0, 2, 3)[:, valid].unsqueeze(0)  # [1, C, Nvalid]
    flat_y = labels[valid].unsqueeze(0)
    for classes in ("present", "all"):
        got = lovasz_softmax(probs, labels, classes=classes)
        ref = lovasz_softmax(flat_p, flat_y, classes=classes, ignore_index=None)
        assert got.item() == pytest.approx(ref.item(), abs=1e-12)
    # Per image: the mean of the per-image filtered losses.
    per = [lovasz_softmax(probs[i][:, valid[i]][None], labels[i][valid[i]][None]) for i in range(2)]
    got = lovasz_softmax(probs, labels, per_image=True)
    assert got.item() == pytest.approx(sum(p.item() for p in per) / 2, abs=1e-12)
    # The probabilities at ignored pixels do not matter.
    scrambled = probs.clone()
    view = scrambled.permute(0, 2, 3, 1)  # [B, H, W, C] view: writes go through to ``scrambled``
    view[~valid] = view[~valid].flip(-1)
    assert not torch.equal(scrambled, probs)
    assert lovasz_softmax(scrambled, labels).item() == pytest.approx(lovasz_softmax(probs, labels).item())


def test_ignore_index_inside_class_range():
    probs, labels = random_case(6, ignore_frac=0.0)
    got = lovasz_softmax(probs, labels, ignore_index=1, classes="all")
    assert got.item() == pytest.approx(brute_lovasz(probs, labels, "all", ignore=1), abs=1e-10)


def test_one_valid_pixel_and_all_ignored():
    probs, labels = random_case(7, ignore_frac=0.0)
    labels[:] = IGNORE
    labels[1, 2, 3] = 2
    one = lovasz_softmax(probs, labels)
    # One pixel, class 2 present: error 1 - p_2, Δ_J({pixel}) = 1.
    assert one.item() == pytest.approx(1.0 - probs[1, 2, 2, 3].item(), abs=1e-12)
    assert one.item() == pytest.approx(brute_lovasz(probs, labels), abs=1e-12)

    labels[:] = IGNORE
    leaf = probs.clone().requires_grad_(True)
    for per_image in (False, True):
        zero = lovasz_softmax(leaf, labels, per_image=per_image)
        assert zero.item() == 0.0 and zero.requires_grad
        zero.backward()
        assert torch.all(leaf.grad == 0)


def test_vertex_value_is_one_minus_iou():
    # At one-hot predictions the extension equals the set function: loss_c = 1 − IoU_c.
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, size=(2, 9, 11))
    pred = np.where(rng.random(labels.shape) < 0.7, labels, rng.integers(0, 3, size=labels.shape))
    probs = torch.nn.functional.one_hot(torch.from_numpy(pred), 3).permute(0, 3, 1, 2).double()
    loss = lovasz_softmax(probs, torch.from_numpy(labels), classes="all")
    iou = ConfusionMatrix().update(pred, labels).compute()
    mean_iou = (iou["iou_background"] + iou["iou_negative"] + iou["iou_positive"]) / 3
    assert loss.item() == pytest.approx(1.0 - mean_iou, abs=1e-12)


def test_perfect_prediction_is_zero():
    labels = torch.randint(0, 3, (2, 8, 8), generator=torch.Generator().manual_seed(1))
    labels[0, 0, :3] = IGNORE
    probs = torch.nn.functional.one_hot(labels.clamp(max=2), 3).permute(0, 3, 1, 2).float()
    for per_image in (False, True):
        for classes in ("present", "all"):
            assert lovasz_softmax(probs, labels, per_image=per_image, classes=classes).item() == 0.0


@pytest.mark.parametrize("num_classes", [2, 3, 5])
def test_uniform_probabilities_give_one_minus_one_over_c(num_classes):
    g = torch.Generator().manual_seed(num_classes)
    labels = torch.randint(0, num_classes, (3, 16, 16), generator=g)
    labels[0, 0, :num_classes] = torch.arange(num_classes)  # every class present
    probs = torch.full((3, num_classes, 16, 16), 1.0 / num_classes)
    for per_image in (False, True):
        got = lovasz_softmax(probs, labels, per_image=per_image, classes="present")
        if per_image:  # images 1 and 2 may miss a class only with vanishing probability at 256 px
            assert all((labels[i] == k).any() for i in range(3) for k in range(num_classes))
        assert got.item() == pytest.approx(1.0 - 1.0 / num_classes, abs=1e-6)


def test_gradient_flows_and_is_finite():
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(2, 3, 12, 10, generator=g, requires_grad=True)
    labels = torch.randint(0, 3, (2, 12, 10), generator=g)
    labels[:, :2] = IGNORE
    loss = lovasz_softmax(logits.softmax(dim=1), labels)
    loss.backward()
    assert torch.isfinite(logits.grad).all()
    assert logits.grad.abs().sum() > 0
    assert torch.all(logits.grad[:, :, :2] == 0)  # ignored pixels get no gradient
    # A small step against the gradient lowers the loss.
    with torch.no_grad():
        stepped = lovasz_softmax((logits - 0.5 * logits.grad / logits.grad.norm()).softmax(dim=1), labels)
    assert stepped.item() < loss.item()


def test_half_precision_input_is_computed_in_float32():
    probs, labels = random_case(8)
    got = lovasz_softmax(probs.bfloat16(), labels)
    assert got.dtype == torch.float32
    assert got.item() == pytest.approx(lovasz_softmax(probs, labels).item(), abs=2e-2)


def test_lovasz_rejects_bad_input():
    probs, labels = random_case(9, ignore_frac=0.0)
    bad = labels.clone()
    bad[0, 0, 0] = 3
    with pytest.raises(ValueError, match="class id 3"):
        lovasz_softmax(probs, bad)
    with pytest.raises(ValueError, match="does not match"):
        lovasz_softmax(probs, labels[:, :2])
    with pytest.raises(ValueError, match="present"):
        lovasz_softmax(probs, labels, classes="presen")
    for classes in ([], [3]):
        with pytest.raises(ValueError, match="class ids"):
            lovasz_softmax(probs, labels, classes=classes)


# --- NT-Xent ----------------------------------------------------------------------------------------------
def loop_nt_xent(a: torch.Tensor, c: torch.Tensor, tau: float) -> float:
    a_rows, c_rows = a.double().tolist(), c.double().tolist()

    def cos(u, v):
        nu = math.sqrt(sum(x * x for x in u))
        nv = math.sqrt(sum(x * x for x in v))
        return sum(x * y for x, y in zip(u, v)) / (nu * nv)

    total = 0.0
    for i, u in enumerate(a_rows):
        den = sum(math.exp(cos(u, v) / tau) for v in c_rows)
        total += -math.log(math.exp(cos(u, c_rows[i]) / tau) / den)
    return total / len(a_rows)


@pytest.mark.parametrize(("n", "d", "tau"), [(2, 5, 0.5), (4, 17, 0.5), (6, 9, 0.1), (3, 8, 2.0)])
def test_nt_xent_matches_loop(n, d, tau):
    g = torch.Generator().manual_seed(n * 100 + d)
    a = torch.randn(n, d, generator=g, dtype=torch.float64)
    c = torch.randn(n, d, generator=g, dtype=torch.float64)
    assert nt_xent(a, c, temperature=tau).item() == pytest.approx(loop_nt_xent(a, c, tau), abs=1e-10)
    # [N, ...] inputs are flattened per row.
    a4, c4 = a.reshape(n, 1, d, 1), c.reshape(n, d, 1)
    assert nt_xent(a4, c4, temperature=tau).item() == pytest.approx(loop_nt_xent(a, c, tau), abs=1e-10)


def test_nt_xent_is_one_directional():
    g = torch.Generator().manual_seed(0)
    a, c = torch.rand(4, 6, generator=g), torch.rand(4, 6, generator=g)
    assert nt_xent(a, c).item() != pytest.approx(nt_xent(c, a).item(), abs=1e-6)
    assert nt_xent(c, a).item() == pytest.approx(loop_nt_xent(c, a, 0.5), abs=1e-5)


def test_nt_xent_value_range_for_non_negative_features():
    lo2, hi2 = math.log(1 + math.exp(-2)), math.log(1 + math.exp(2))
    eye2 = torch.eye(2, 5)
    assert nt_xent(eye2, eye2).item() == pytest.approx(lo2, abs=1e-6)  # ≈ 0.127, the N = 2 minimum
    assert nt_xent(eye2, eye2.flip(0)).item() == pytest.approx(hi2, abs=1e-6)  # ≈ 2.127, the maximum
    same = torch.ones(2, 5)
    assert nt_xent(same, same).item() == pytest.approx(math.log(2), abs=1e-6)  # chance level
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        a, c = torch.rand(2, 7, generator=g), torch.rand(2, 7, generator=g)  # post-ReLU-like
        assert lo2 - 1e-6 <= nt_xent(a, c).item() <= hi2 + 1e-6
    eye4 = torch.eye(4, 9)
    assert nt_xent(eye4, eye4).item() == pytest.approx(math.log(1 + 3 * math.exp(-2)), abs=1e-6)
    assert nt_xent(torch.ones(4, 3), torch.ones(4, 3)).item() == pytest.approx(math.log(4), abs=1e-6)


def test_nt_xent_gradient_and_errors():
    g = torch.Generator().manual_seed(2)
    a = torch.randn(3, 10, generator=g, requires_grad=True)
    c = torch.randn(3, 10, generator=g, requires_grad=True)
    nt_xent(a, c).backward()
    assert torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0
    assert torch.isfinite(c.grad).all() and c.grad.abs().sum() > 0
    # An all-zero row stays finite (eps 1e-12 in the normalisation).
    z = nt_xent(torch.zeros(2, 4), torch.rand(2, 4, generator=g))
    assert z.item() == pytest.approx(math.log(2), abs=1e-6)
    with pytest.raises(ValueError, match="same N"):
        nt_xent(torch.ones(2, 3), torch.ones(3, 3))
    with pytest.raises(ValueError, match="features"):
        nt_xent(torch.ones(2, 3), torch.ones(2, 4))
    with pytest.raises(ValueError, match="temperature"):
        nt_xent(torch.ones(2, 3), torch.ones(2, 3), temperature=0.0)


def test_cross_entropy_equals_torch_and_is_zero_without_labels():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 3, 5, 6, generator=g, requires_grad=True)
    target = torch.randint(0, 3, (2, 5, 6), generator=g)
    target[0, :2] = 255
    weight = torch.tensor([1.0, 4.0, 10.0])
    for w in (None, weight):
        ref = F.cross_entropy(logits, target, weight=w, ignore_index=255)
        assert torch.equal(cross_entropy(logits, target, weight=w), ref)
    empty = cross_entropy(logits, torch.full_like(target, 255), weight=weight)
    assert empty.item() == 0.0
    empty.backward()
    assert logits.grad is not None and logits.grad.abs().sum() == 0
