"""The loss terms and the discriminators' objective: known values and gradients."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from depthcli.train import losses


# ----------------------------------------------------------------------------- known values


def test_masked_l1_ignores_zero_ground_truth():
    pred = torch.tensor([[[[10.0, 99.0], [30.0, 7.0]]]])
    target = torch.tensor([[[[12.0, 0.0], [30.0, 0.0]]]])
    value = losses.l1_masked(pred, target, target > 0, max_depth_m=80.0)
    assert value.item() == pytest.approx((2.0 + 0.0) / 2 / 80.0)  # the 99 and 7 at gt = 0 do not count
    assert losses.l1_all(pred, target, 80.0).item() == pytest.approx((2 + 99 + 0 + 7) / 4 / 80.0)


def test_log_l1_is_a_relative_error_over_the_valid_pixels():
    pred = torch.tensor([[[[6.0, 99.0], [60.0, 0.0]]]])
    target = torch.tensor([[[[5.0, 0.0], [50.0, 20.0]]]])
    value = losses.log_l1_masked(pred, target, target > 0, min_depth_m=0.5)
    # 1 m off at 5 m costs what 10 m off at 50 m does; the 0 prediction counts as min_depth_m
    expected = (2 * math.log(1.2) + math.log(20.0 / 0.5)) / 3
    assert value.item() == pytest.approx(expected, rel=1e-6)
    assert losses.depth_error("log", pred, target, target > 0, 0.5, 80.0).item() == pytest.approx(expected, rel=1e-6)
    assert losses.depth_error("l1", pred, target, target > 0, 0.5, 80.0).item() == pytest.approx((1 + 10 + 20) / 3 / 80)


def test_log_l1_weighs_a_near_pixel_over_a_far_one_where_l1_weighs_them_alike():
    target = torch.tensor([[[[5.0, 50.0]]]])
    pred = torch.tensor([[[[7.0, 40.0]]]], requires_grad=True)
    losses.log_l1_masked(pred, target, target > 0, 0.5).backward()
    near, far = pred.grad[0, 0, 0].tolist()
    assert near > 0 > far and near == pytest.approx(-far * 40.0 / 7.0)  # |d log p| = 1 / p
    pred.grad = None
    losses.l1_masked(pred, target, target > 0, 80.0).backward()
    assert pred.grad[0, 0, 0].tolist() == pytest.approx([1 / 160, -1 / 160])
    empty = torch.zeros_like(target, dtype=torch.bool)
    assert losses.log_l1_masked(pred, target, empty, 0.5).item() == 0.0


def test_scale_aligned_scales_only_the_samples_asked_by_their_median_ratio():
    target = torch.tensor([[[[10.0, 20.0], [40.0, 0.0]]], [[[10.0, 20.0], [40.0, 0.0]]]])
    pred = torch.tensor([[[[5.0, 10.0], [20.0, 99.0]]], [[[5.0, 10.0], [20.0, 99.0]]]], requires_grad=True)
    aligned = losses.scale_aligned(pred, target, target > 0, torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(aligned[0], torch.tensor([[[10.0, 20.0], [40.0, 198.0]]]))  # x2: the median ratio
    torch.testing.assert_close(aligned[1], pred[1])  # not asked: unchanged
    assert losses.l1_masked(aligned[:1], target[:1], target[:1] > 0, 80.0).item() == 0.0  # right shape, wrong scale
    aligned.sum().backward()
    torch.testing.assert_close(pred.grad[:, 0, 0, 0], torch.tensor([2.0, 1.0]))  # the scale is a constant
    empty = losses.scale_aligned(pred, torch.zeros_like(target), torch.zeros_like(target, dtype=torch.bool),
                                 torch.ones(2))
    torch.testing.assert_close(empty, pred)  # nothing to align to


def test_smoothness_weights_fall_at_image_edges():
    rgb = torch.zeros(1, 3, 4, 6)
    rgb[:, :, :, 3:] = 1.0  # a vertical edge between columns 2 and 3
    weight_x, weight_y = losses.edge_weights(rgb)
    assert weight_x[0, 0, 0, 2].item() == pytest.approx(torch.exp(torch.tensor(-1.0)).item())
    assert weight_x[0, 0, 0, 0].item() == 1.0 and torch.all(weight_y == 1.0)
    step = torch.zeros(1, 1, 4, 6)
    step[:, :, :, 3:] = 8.0
    # the same depth step costs less where the image has an edge than where it has none
    assert losses.smoothness(step, rgb, 80.0) < losses.smoothness(step, torch.zeros_like(rgb), 80.0)


def test_weighted_bce_only_counts_its_domain():
    logits = torch.tensor([0.0, 100.0]).view(2, 1, 1, 1)
    only_first = losses.weighted_bce(logits, True, torch.tensor([1.0, 0.0]))
    assert only_first.item() == pytest.approx(0.6931, abs=1e-4)
    assert losses.weighted_bce(logits, True, torch.zeros(2)).item() == 0.0


# ----------------------------------------------------------------------------- the loop


def test_discriminator_loss_is_half_the_real_and_fake_cross_entropies():
    zero = torch.zeros(2, 1, 2, 2)  # logit 0: BCE = ln 2 for either label
    assert losses.discriminator_loss(zero, zero, torch.ones(2)).item() == pytest.approx(math.log(2))
    sure = torch.full((2, 1, 2, 2), 20.0)  # confident "real" on both: right on real, wrong on fake
    value = losses.discriminator_loss(sure, sure, torch.ones(2)).item()
    assert value == pytest.approx(0.5 * (F.softplus(torch.tensor(-20.0)) + F.softplus(torch.tensor(20.0))).item())
    assert losses.discriminator_loss(zero, zero, torch.zeros(2)).item() == 0.0  # no sample of its domain


def test_adversarial_loss_asks_each_discriminator_about_its_own_domain():
    says_real, says_fake = torch.full((2, 1, 1, 1), 20.0), torch.full((2, 1, 1, 1), -20.0)
    synthetic = torch.tensor([1.0, 0.0])  # sample 0 from Virtual KITTI, sample 1 from KITTI
    # D_S fooled on the synthetic sample, D_R fooled on the real one: near 0
    assert losses.adversarial_loss(says_real, says_real, synthetic).item() == pytest.approx(0.0, abs=1e-6)
    # D_S not fooled: only the synthetic sample's term counts, 20 nats
    assert losses.adversarial_loss(says_fake, says_real, synthetic).item() == pytest.approx(20.0, rel=1e-6)


def test_weighted_sum_uses_only_the_terms_present():
    terms = {"dg": torch.tensor(0.5), "sg": torch.tensor(2.0)}
    assert losses.weighted_sum(terms, {"dg": 100.0, "sg": 150.0, "adv": 10.0}).item() == pytest.approx(350.0)


# ----------------------------------------------------------------------------- gradients


def test_l1_masked_with_an_empty_mask_is_zero_with_a_finite_zero_gradient():
    pred = torch.full((1, 1, 4, 4), 7.0, requires_grad=True)
    value = losses.l1_masked(pred, torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4, dtype=torch.bool), 80.0)
    value.backward()
    assert value.item() == 0.0
    assert torch.isfinite(pred.grad).all() and (pred.grad == 0).all()


def test_l1_gradients_point_towards_the_target_at_valid_pixels_only():
    pred = torch.tensor([[[[10.0, 30.0]]]], requires_grad=True)
    target = torch.tensor([[[[20.0, 0.0]]]])
    losses.l1_masked(pred, target, target > 0, 80.0).backward()
    assert pred.grad[0, 0, 0, 0].item() == pytest.approx(-1 / 80.0) and pred.grad[0, 0, 0, 1].item() == 0.0
    pred.grad = None
    losses.l1_all(pred, target, 80.0).backward()
    assert pred.grad.flatten().tolist() == pytest.approx([-1 / 160.0, 1 / 160.0])


def test_smoothness_gradient_flattens_depth_and_is_finite_on_a_flat_map():
    flat = torch.full((1, 1, 6, 6), 10.0, requires_grad=True)
    value = losses.smoothness(flat, torch.rand(1, 3, 6, 6), 80.0)
    value.backward()
    assert value.item() == 0.0 and torch.isfinite(flat.grad).all()
    bumpy = torch.full((1, 1, 6, 6), 10.0)
    bumpy[..., 3, 3] = 20.0
    bumpy.requires_grad_()
    losses.smoothness(bumpy, torch.zeros(1, 3, 6, 6), 80.0).backward()
    assert bumpy.grad[0, 0, 3, 3] > 0  # lowering the bump lowers the loss


def test_weighted_bce_gradient_is_zero_for_the_other_domain():
    logits = torch.zeros(2, 1, 2, 2, requires_grad=True)
    losses.weighted_bce(logits, True, torch.tensor([1.0, 0.0])).backward()
    assert (logits.grad[0] < 0).all() and (logits.grad[1] == 0).all()
