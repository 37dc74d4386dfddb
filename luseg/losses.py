"""Training losses: Lovász-Softmax and the one-directional NT-Xent.

- ``lovasz_softmax``: Berman, Rannen Triki and Blaschko, "The Lovász-Softmax loss", CVPR 2018, with the
  semantics of their reference code, re-written here without its
  defects (string identity tests, the one-valid-pixel squeeze, a
  hard-coded ignore label).
- ``nt_xent``: the contrastive term of LuSeg Stage II.
- ``cross_entropy``: the baselines' pixel cross-entropy, which is 0 rather than NaN on a batch with no
  labelled pixel (identical to ``F.cross_entropy`` whenever one pixel is labelled).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from luseg import IGNORE_INDEX

__all__ = ["cross_entropy", "lovasz_grad", "lovasz_softmax", "nt_xent", "segmentation_loss"]


def cross_entropy(
    logits: torch.Tensor,
    target: torch.Tensor,
    weight: torch.Tensor | None = None,
    ignore_index: int = IGNORE_INDEX,
) -> torch.Tensor:
    """Mean pixel cross-entropy over the pixels whose label is not `ignore_index` (`F.cross_entropy`).

    Where no pixel is labelled, `F.cross_entropy` divides 0 by 0 and the trainer would stop on a NaN
    loss; here the loss is then 0, still connected to `logits` so backward gives zero gradients.
    """
    if not bool((target != ignore_index).any()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits, target, weight=weight, ignore_index=ignore_index)


def lovasz_grad(gt_sorted: torch.Tensor) -> torch.Tensor:
    """Gradient of the Lovász extension of the Jaccard loss at errors sorted in decreasing order.

    ``gt_sorted`` [..., P] holds 0/1 foreground indicators permuted like the sorted errors. With G = Σ fg,
    J_k = 1 − (G − cumsum(fg)_k) / (G + cumsum(1 − fg)_k) is the Jaccard loss of the top-k error set, and the
    result is g_1 = J_1, g_k = J_k − J_{k−1} (Berman et al. 2018, Alg. 1). The union is never 0: it is at
    least 1 from k = 1 on, whether or not the class has foreground pixels.
    """
    gts = gt_sorted.sum(dim=-1, keepdim=True)
    intersection = gts - gt_sorted.cumsum(dim=-1)
    union = gts + (1.0 - gt_sorted).cumsum(dim=-1)
    jaccard = 1.0 - intersection / union
    return torch.cat([jaccard[..., :1], jaccard[..., 1:] - jaccard[..., :-1]], dim=-1)


def _class_mask(
    classes: str | Sequence[int], fg: torch.Tensor, num_classes: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Which classes enter each group's mean: bool [G, C], and its per-group count."""
    groups = fg.shape[0]
    if isinstance(classes, str):
        if classes == "present":
            mask = fg.sum(dim=-1) > 0
        elif classes == "all":
            mask = torch.ones(groups, num_classes, dtype=torch.bool, device=fg.device)
        else:
            raise ValueError(f"classes must be 'present', 'all' or a list of class ids, got {classes!r}")
    else:
        ids = [int(c) for c in classes]
        if not ids or any(not 0 <= c < num_classes for c in ids):
            raise ValueError(f"classes must list class ids in 0..{num_classes - 1}, got {classes!r}")
        mask = torch.zeros(groups, num_classes, dtype=torch.bool, device=fg.device)
        mask[:, ids] = True
    return mask, mask.sum(dim=-1)


def lovasz_softmax(
    probs: torch.Tensor,
    labels: torch.Tensor,
    *,
    classes: str | Sequence[int] = "present",
    per_image: bool = False,
    ignore_index: int | None = IGNORE_INDEX,
) -> torch.Tensor:
    """Multi-class Lovász-Softmax loss of probabilities ``probs`` [B, C, ...] against ``labels`` [B, ...].

    Semantics (those of the reference code):
    - ``probs`` are probabilities (softmax already applied); half-precision inputs are computed in float32;
    - pixels labelled ``ignore_index`` are removed before sorting; any other label outside 0..C-1 raises
      ValueError (the reference would count it as a pixel of no class);
    - ``per_image=False``: all pixels of the batch form one set; ``per_image=True``: one loss per image,
      then the plain mean over the B images (a fully ignored image contributes 0, the reference's
      ``empty=0``);
    - ``classes``: ``"present"`` averages over the classes with at least one ground-truth pixel in the set
      (the batch, or each image); ``"all"`` over every class (absent classes are penalised for their
      false-positive probability); a list of ids averages over exactly those;
    - per class c: errors |1[label = c] − p_c| sorted in decreasing order, dotted with ``lovasz_grad``;
    - a set with no valid pixel, or no class selected, gives 0 (still attached to the graph).

    Vectorised over classes and images: the [G, C, P] error tensor is sorted once along its last axis.
    Ignored pixels get error −1, so they sort after every valid pixel and are then zeroed; the gradient
    weights of the valid pixels are therefore exactly those of the filtered set.
    """
    if probs.dim() < 2 or probs.shape[1] < 2:
        raise ValueError(f"probs must be [B, C, ...] with C >= 2 classes, got shape {tuple(probs.shape)}")
    batch, num_classes = probs.shape[:2]
    if tuple(labels.shape) != (batch, *probs.shape[2:]):
        raise ValueError(
            f"labels shape {tuple(labels.shape)} does not match probs shape {tuple(probs.shape)}"
        )
    if probs.dtype in (torch.float16, torch.bfloat16):
        probs = probs.float()  # cumsum of pixel counts must stay exact
    p = probs.reshape(batch, num_classes, -1)
    y = labels.reshape(batch, -1).to(device=p.device, dtype=torch.long)
    if not per_image:
        p = p.transpose(0, 1).reshape(1, num_classes, -1)
        y = y.reshape(1, -1)
    valid = torch.ones_like(y, dtype=torch.bool) if ignore_index is None else y != ignore_index
    if bool((valid & ((y < 0) | (y >= num_classes))).any()):
        bad = y[valid & ((y < 0) | (y >= num_classes))][0].item()
        raise ValueError(f"labels hold class id {bad}; expected 0..{num_classes - 1} or {ignore_index}")

    class_ids = torch.arange(num_classes, device=p.device).view(1, num_classes, 1)
    fg = ((y.unsqueeze(1) == class_ids) & valid.unsqueeze(1)).to(p.dtype)  # [G, C, P]
    errors = (fg - p).abs()
    errors = torch.where(valid.unsqueeze(1), errors, torch.full_like(errors, -1.0))
    errors_sorted, perm = torch.sort(errors, dim=-1, descending=True)
    grad = lovasz_grad(fg.gather(-1, perm))
    per_class = (errors_sorted.clamp(min=0.0) * grad).sum(dim=-1)  # [G, C]

    mask, count = _class_mask(classes, fg, num_classes)
    per_group = (per_class * mask).sum(dim=-1) / count.clamp(min=1)
    return per_group.mean()


def nt_xent(anchors: torch.Tensor, candidates: torch.Tensor, temperature: float = 0.5) -> torch.Tensor:
    """One-directional InfoNCE over the batch with positives on the diagonal.

    ``anchors`` and ``candidates`` are [N, D] (any [N, ...] is flattened from dim 1). Rows are L2-normalised
    (F.normalize, dim 1, eps 1e-12); logits = â·ĉᵀ / τ, minus each row's maximum; the loss is the
    cross-entropy with targets 0..N−1, averaged over the N rows. No symmetric term, no intra-branch
    negatives. Half-precision inputs are computed in float32.
    """
    if anchors.dim() < 2 or anchors.shape[0] != candidates.shape[0]:
        raise ValueError(
            f"anchors and candidates must be [N, D] with the same N, got {tuple(anchors.shape)} "
            f"and {tuple(candidates.shape)}"
        )
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    a = anchors.flatten(1)
    c = candidates.flatten(1)
    if a.shape[1] != c.shape[1]:
        raise ValueError(f"anchors have {a.shape[1]} features but candidates have {c.shape[1]}")
    if a.dtype in (torch.float16, torch.bfloat16) or c.dtype in (torch.float16, torch.bfloat16):
        a, c = a.float(), c.float()
    a = F.normalize(a, dim=1, eps=1e-12)
    c = F.normalize(c, dim=1, eps=1e-12)
    logits = a @ c.T / temperature
    # The shift leaves the loss unchanged; detached so it carries no gradient of its own.
    logits = logits - logits.max(dim=1, keepdim=True).values.detach()
    targets = torch.arange(a.shape[0], device=a.device)
    return F.cross_entropy(logits, targets)


def segmentation_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    *,
    lovasz_weight: float,
    ce_weight: float,
    class_weights: Sequence[float] | None = None,
    ignore_index: int = IGNORE_INDEX,
    lovasz_classes: str | Sequence[int] = "present",
    lovasz_per_image: bool = False,
) -> dict[str, torch.Tensor]:
    """{"seg": lovasz_weight · Lovász + ce_weight · CE(class_weights), and each term that is on}.

    The loss composition switch of every method: LuSeg's reference is Lovász alone (1, 0),
    the baselines' is plain CE (0, 1). Terms with weight 0 are not computed.
    """
    terms: dict[str, torch.Tensor] = {}
    seg = logits.new_zeros((), dtype=torch.float32)
    if lovasz_weight:
        probs = F.softmax(logits.float(), dim=1)
        terms["lovasz"] = lovasz_softmax(
            probs, target, classes=lovasz_classes, per_image=lovasz_per_image, ignore_index=ignore_index
        )
        seg = seg + lovasz_weight * terms["lovasz"]
    if ce_weight:
        weight = None if class_weights is None else logits.new_tensor(list(class_weights)).float()
        terms["ce"] = cross_entropy(logits.float(), target, weight=weight, ignore_index=ignore_index)
        seg = seg + ce_weight * terms["ce"]
    return {"seg": seg, **terms}
