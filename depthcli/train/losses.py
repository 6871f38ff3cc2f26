"""The paper's loss terms (section 3) and the discriminators' objective, as pure functions of tensors.

Normalisation (so that the paper's weights 150 / 100 / 10 / 1 keep comparable meaning at any
depth range): depth differences are divided by ``max_depth_m`` (80 m), so an L1 term of 0.01
means a mean error of 0.8 m. The SG term (eq. 1) is a mean over the scan's returns
(:func:`l1_masked` with ``y_s > 0``, the default) or over **all** pixels (:func:`l1_all`, eq. 1
as printed); the DG term is a mean over the valid pixels ``M`` only (eq. 4). The adversarial
terms are the usual binary cross-entropy means.

``depthmt train-dg`` (DG from raw scans alone) scores in metres instead, on the held-out returns
of each scan split (:func:`scan_loss`).

Shapes: depth ``B x 1 x H x W`` metres, RGB ``B x 3 x H x W`` in [0, 1], masks ``B x 1 x H x W``
bool, per-sample weights ``B`` float.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def l1_all(pred_m: torch.Tensor, target_m: torch.Tensor, max_depth_m: float) -> torch.Tensor:
    """Mean over every pixel of ``|pred - target| / max_depth_m`` (paper eq. 1, SG)."""
    return (pred_m - target_m).abs().mean() / max_depth_m


def l1_masked(pred_m: torch.Tensor, target_m: torch.Tensor, valid: torch.Tensor, max_depth_m: float) -> torch.Tensor:
    """Mean over pixels where ``valid`` of ``|pred - target| / max_depth_m`` (paper eq. 4, DG).

    Pixels outside ``valid`` (zeros of a real ground truth) contribute nothing, not even to the
    denominator. Returns 0 (with a gradient path) when nothing is valid.
    """
    return masked_mean((pred_m - target_m).abs(), valid) / max_depth_m


def masked_mean(error: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of ``error`` over the pixels where ``valid``; 0 (with a gradient path) when none is."""
    weight = valid.to(error.dtype)
    return (error * weight).sum() / weight.sum().clamp_min(1.0)


def log_l1_masked(pred_m: torch.Tensor, target_m: torch.Tensor, valid: torch.Tensor, min_depth_m: float) -> torch.Tensor:
    """Mean over pixels where ``valid`` of ``|log pred - log target|`` (``"depth_loss": "log"``).

    A relative error: 1 m off at 5 m costs what 10 m off at 50 m does, as Abs Rel counts it, where the
    L1 terms weigh every metre alike (so the many far pixels of a driving scene dominate). Depths are
    clamped to ``min_depth_m`` first. Returns 0 (with a gradient path) when nothing is valid.
    """
    return masked_mean((pred_m.clamp_min(min_depth_m).log() - target_m.clamp_min(min_depth_m).log()).abs(), valid)


def depth_error(kind: str, pred_m: torch.Tensor, target_m: torch.Tensor, valid: torch.Tensor,
                min_depth_m: float, max_depth_m: float) -> torch.Tensor:
    """The SG / DG depth term of ``"depth_loss"`` ``kind``: ``"l1"`` (:func:`l1_masked`, the paper's)
    or ``"log"`` (:func:`log_l1_masked`), over the pixels where ``valid``."""
    if kind == "log":
        return log_l1_masked(pred_m, target_m, valid, min_depth_m)
    return l1_masked(pred_m, target_m, valid, max_depth_m)


def scale_aligned(pred_m: torch.Tensor, target_m: torch.Tensor, valid: torch.Tensor, align: torch.Tensor) -> torch.Tensor:
    """``pred_m`` with each sample where ``align`` (``B``, 1 = yes) scaled by its median of target / pred.

    The scale is taken over the sample's ``valid`` pixels and detached: such a sample teaches the
    depth map's shape, not its absolute level. Samples without ``align`` or without a valid pixel
    pass unchanged.
    """
    ratio = target_m / pred_m.detach().clamp_min(1e-3)
    scales = []
    for b in range(pred_m.shape[0]):
        mine = ratio[b][valid[b]]
        scales.append(mine.median() if bool(align[b] > 0) and mine.numel() else ratio.new_ones(()))
    return pred_m * torch.stack(scales).view(-1, 1, 1, 1)


def edge_weights(rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Edge-aware weights ``exp(-mean_c |d rgb|)`` along x (``B x 1 x H x W-1``) and y (``B x 1 x H-1 x W``).

    The weight falls where the image has an edge, so depth may change there (the paper prints
    the exponent without its minus sign; edge-aware smoothing needs it).
    """
    grad_x = (rgb[:, :, :, 1:] - rgb[:, :, :, :-1]).abs().mean(1, keepdim=True)
    grad_y = (rgb[:, :, 1:, :] - rgb[:, :, :-1, :]).abs().mean(1, keepdim=True)
    return torch.exp(-grad_x), torch.exp(-grad_y)


def smoothness(depth_m: torch.Tensor, rgb: torch.Tensor, max_depth_m: float) -> torch.Tensor:
    """Edge-aware smoothness ``|d G(x)| exp(-|d x|)`` summed over both axes (paper eq. 6).

    Depth gradients are taken on ``depth / max_depth_m`` and averaged over pixels.
    """
    depth = depth_m / max_depth_m
    weight_x, weight_y = edge_weights(rgb)
    dx = (depth[:, :, :, 1:] - depth[:, :, :, :-1]).abs()
    dy = (depth[:, :, 1:, :] - depth[:, :, :-1, :]).abs()
    return (dx * weight_x).mean() + (dy * weight_y).mean()


def weighted_bce(logits: torch.Tensor, is_real: bool, sample_weight: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of patch logits ``B x 1 x h x w`` against real/fake, averaged over the
    samples with ``sample_weight`` 1 (e.g. only the synthetic ones for D_S). 0 if there are none.

    Every sample still passes through the discriminator (weight 0 for the other domain), so
    every process of a distributed run uses the same parameters in every step.
    """
    target = torch.full_like(logits, 1.0 if is_real else 0.0)
    per_sample = F.binary_cross_entropy_with_logits(logits, target, reduction="none").flatten(1).mean(1)
    return (per_sample * sample_weight).sum() / sample_weight.sum().clamp_min(1.0)


def discriminator_loss(real_logits: torch.Tensor, fake_logits: torch.Tensor, sample_weight: torch.Tensor) -> torch.Tensor:
    """One discriminator's objective: ``0.5 * (BCE(real, 1) + BCE(fake, 0))`` over its domain's samples.

    ``real_logits`` score ``(x, y_d)``, ``fake_logits`` score ``(x, G(x))``; both ``B x 1 x h x w``.
    D_S gets ``sample_weight`` = 1 for synthetic samples, D_R for real ones (:func:`weighted_bce`).
    """
    return 0.5 * (weighted_bce(real_logits, True, sample_weight) + weighted_bce(fake_logits, False, sample_weight))


def adversarial_loss(logits_s: torch.Tensor, logits_r: torch.Tensor, synthetic: torch.Tensor) -> torch.Tensor:
    """The generator's adversarial term: fool D_S on synthetic samples and D_R on real ones.

    ``logits_s`` / ``logits_r``: D_S / D_R on ``(x, G(x))``, ``B x 1 x h x w``; ``synthetic``: ``B``
    float, 1 = Virtual KITTI.
    """
    return weighted_bce(logits_s, True, synthetic) + weighted_bce(logits_r, True, 1.0 - synthetic)


def weighted_sum(terms: dict[str, torch.Tensor], weights: dict[str, float]) -> torch.Tensor:
    """``sum(weights[name] * term)`` over the terms present (eq. 7 of the paper, with its weights)."""
    return sum(weights[name] * value for name, value in terms.items())


def scan_loss(dense: torch.Tensor, source: torch.Tensor, target: torch.Tensor, input_weight: float,
              kind: str = "l1+rmse") -> torch.Tensor | None:
    """``depthmt train-dg``'s loss, metres: the error on the held-out returns and at the input's own returns.

    ``kind`` ``"l1"``: the mean absolute error at the held-out returns (``target > 0``);
    ``"l1+rmse"``: that plus their root mean squared error over the batch. Plus ``input_weight``
    times the L1 at the input's returns (``source > 0``), except in samples whose input is
    dense (SG's output: no measurement). All ``B x 1 x H x W`` metres, 0 = none.

    Returns:
        The loss, or None when the batch holds no held-out return.
    """
    held_out, given = target > 0, source > 0
    if not held_out.any():
        return None
    error = (dense - target)[held_out]
    loss = error.abs().mean()
    if kind == "l1+rmse":
        loss = loss + error.square().mean().add(1e-6).sqrt()
    measured = given & ~given.flatten(1).all(dim=1).view(-1, 1, 1, 1)  # a dense input (SG's output) is no measurement
    if input_weight > 0 and measured.any():
        loss = loss + input_weight * (dense - source).abs()[measured].mean()
    return loss
