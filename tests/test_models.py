"""Shapes, bounds, batching and the SG -> DG composition."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from depthcli.config import PRESETS, ModelConfig
from depthcli.inference import DepthPredictor, fold_batchnorm
from depthcli.models import DepthModel, Discriminator


@pytest.fixture(scope="module")
def predictor(tiny_model):
    return DepthPredictor(tiny_model, "cpu", "fp32")


@pytest.mark.parametrize("size", [(375, 1242), (33, 47), (1, 1), (64, 64)])
def test_any_size_comes_back_the_same_size_and_bounded(predictor, size):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    sparse = np.where(rng.uniform(size=size) < 0.05, rng.uniform(1, 70, size), 0).astype(np.float32)
    for out in (predictor.estimate([rgb])[0], predictor.complete([sparse])[0]):
        assert out.shape == size and out.dtype == np.float32
        assert np.all(out > 0) and np.all(out <= predictor.config.max_depth_m)


def test_batch_equals_one_by_one(predictor):
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 256, (40, 56, 3), dtype=np.uint8) for _ in range(3)]
    images.append(rng.integers(0, 256, (30, 20, 3), dtype=np.uint8))  # a different size in the mix
    together = predictor.estimate(images, batch_size=4)
    alone = [predictor.estimate([im], batch_size=1)[0] for im in images]
    for a, b in zip(together, alone):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_estimate_is_dg_of_sg_and_folding_keeps_outputs(predictor, tiny_model):
    rgb = np.random.default_rng(2).integers(0, 256, (32, 64, 3), dtype=np.uint8)
    x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255
    with torch.no_grad():
        expected = tiny_model.dg(tiny_model.sg(x))[0, 0].numpy()
        sparse = tiny_model.sg(x)
        completed = tiny_model.dg(sparse)[0, 0].numpy()
    np.testing.assert_allclose(predictor.estimate([rgb])[0], expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(predictor.complete([sparse[0, 0].numpy()], keep_input=False, bracket=False)[0], completed,
                               rtol=1e-4, atol=1e-4)
    folded = fold_batchnorm(DepthPredictor(tiny_model, "cpu").model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())


def test_complete_needs_no_rgb_and_uses_its_input(predictor):
    empty = np.zeros((32, 32), np.float32)
    near = empty.copy()
    near[16:, :] = 3.0
    a, b = predictor.complete([empty, near])
    assert not np.allclose(a, b)


def test_gradients_reach_sg_through_dg(tiny_config):
    model = DepthModel(tiny_config).train()
    sparse, dense = model(torch.rand(2, 3, 32, 32))
    assert sparse.shape == dense.shape == (2, 1, 32, 32)
    dense.mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.sg.parameters() if p.requires_grad)


def test_discriminator_sees_rgb_and_depth(tiny_config):
    rgb, depth = torch.rand(2, 3, 32, 64, requires_grad=True), (torch.rand(2, 1, 32, 64) * 80).requires_grad_()
    logits = Discriminator(tiny_config)(rgb, depth)
    assert logits.shape[:2] == (2, 1) and logits.shape[2] < 32  # a patch map, not one score
    logits.sum().backward()
    assert rgb.grad.abs().sum() > 0 and depth.grad.abs().sum() > 0  # both inputs reach the score


def test_discriminator_learns_to_tell_two_depth_maps_apart(tiny_config):
    from depthcli.train.losses import discriminator_loss

    torch.manual_seed(0)
    disc = Discriminator(tiny_config).train()
    optimiser = torch.optim.Adam(disc.parameters(), lr=1e-2)
    rgb = torch.rand(4, 3, 32, 32)
    rows = torch.linspace(60.0, 5.0, 32).view(1, 1, 32, 1).expand(4, 1, 32, 32)  # road-like: far at the top
    real, fake = rows.clone(), rows.flip(2)  # the same values upside down
    weight = torch.ones(4)
    for _ in range(30):
        logits = disc(torch.cat([rgb, rgb]), torch.cat([real, fake]))
        loss = discriminator_loss(*logits.chunk(2), weight)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    disc.eval()
    with torch.no_grad():
        assert disc(rgb, real).mean() > 0 > disc(rgb, fake).mean()


def test_single_arch_is_the_sn_ablation(tiny_config):
    model = DepthModel(ModelConfig(**{**tiny_config.to_dict(), "arch": "single"}))
    assert model.dg is None and not model.can_complete
    with pytest.raises(RuntimeError):
        model.complete(torch.zeros(1, 1, 8, 8))


def test_config_round_trip_and_refuses_unknown_keys():
    config = PRESETS["small"]
    assert ModelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({**config.to_dict(), "base_widht": 3})
    assert PRESETS["paper"].stride == 32


def test_bf16_is_close_to_fp32(tiny_model):
    rgb = np.random.default_rng(3).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    fp32 = DepthPredictor(tiny_model, "cpu", "fp32").estimate([rgb])[0]
    bf16 = DepthPredictor(tiny_model, "cpu", "bf16").estimate([rgb])[0]
    assert np.median(np.abs(bf16 - fp32) / fp32) < 0.01


def test_fp16_is_refused_on_cpu(tiny_model):
    from depthcli.errors import DepthmtError

    with pytest.raises(DepthmtError, match="fp16"):
        DepthPredictor(tiny_model, "cpu", "fp16")


def _halves_its_error_on_a_constant_scene(dg, sparse: torch.Tensor) -> bool:
    """30 Adam steps towards a 12 m plane: does DG's L1 fall below half of where it started?"""
    target = torch.full_like(sparse, 12.0)
    optimiser = torch.optim.Adam(dg.parameters(), lr=1e-2)
    first = None
    for _ in range(30):
        loss = (dg(sparse) - target).abs().mean()
        first = first if first is not None else loss.item()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return loss.item() < 0.5 * first


@pytest.mark.parametrize("dg_input", ["fill", "snap"])
def test_fill_input_dg_starts_as_its_fill_and_learns_a_residual(dg_input):
    import dataclasses

    from depthcli.fills import pyramid_fill
    from depthcli.models import DenseGenerator

    config = dataclasses.replace(PRESETS["tiny"], dg_input=dg_input)
    dg = DenseGenerator(config)
    sparse = torch.zeros(2, 1, 16, 24)
    sparse[:, :, ::4, ::3] = torch.rand(2, 1, 4, 8) * 20 + 5
    snaps = {"rtol": 0.02, "atol": 1e-3} if dg_input == "snap" else {}  # the snaps start at ~1 %
    torch.testing.assert_close(dg(sparse), pyramid_fill(sparse, config.num_levels)[0], **snaps)
    assert _halves_its_error_on_a_constant_scene(dg, sparse)


@pytest.mark.parametrize("dg_input", ["fill", "snap"])
def test_dg_answers_far_returns_beyond_max_depth_and_no_further_than_their_fill(dg_input):
    import dataclasses

    from depthcli.fills import pyramid_fill
    from depthcli.models import DenseGenerator

    config = dataclasses.replace(PRESETS["tiny"], dg_input=dg_input)
    dg = DenseGenerator(config)
    sparse = torch.zeros(1, 1, 16, 24)
    sparse[:, :, ::4, :12:3] = 20.0  # near returns on the left,
    sparse[:, :, ::4, 12::3] = 110.0  # returns past max_depth_m (80 m) on the right
    fill = pyramid_fill(sparse, config.num_levels)[0]
    out = dg(sparse)
    assert out[..., 13:].min() > config.max_depth_m  # not cut to 80 m
    with torch.no_grad():  # a DG pushing every pixel far stays within max(max_depth_m, fill)
        dg.head.conv.bias.fill_(50.0)
    out = dg(sparse)
    assert torch.all(out <= torch.clamp(fill, min=config.max_depth_m) + 1e-4)
    assert torch.isclose(out[0, 0, 0, 0], torch.tensor(config.max_depth_m))


@pytest.mark.parametrize("dg_input", ["fill", "snap"])
def test_dg_carries_its_answer_up_above_the_scan(dg_input):
    import dataclasses

    from depthcli.models import DenseGenerator

    config = dataclasses.replace(PRESETS["tiny"], dg_input=dg_input)
    dg = DenseGenerator(config).eval()
    sparse = torch.zeros(1, 1, 32, 24)
    sparse[:, :, 20::2, ::3] = torch.rand(1, 1, 6, 8) * 20 + 5  # a scan's rings in the lower rows only
    torch.manual_seed(0)
    with torch.no_grad():  # a trained DG's answer varies from row to row
        torch.nn.init.normal_(dg.head.conv.weight, std=0.05)
        out = dg(sparse)
    assert out[0, 0, 20:].std(dim=0).mean() > 0.1
    # above the top ring: each column repeats DG's answer at its first row below it, not a depth of its own
    torch.testing.assert_close(out[0, 0, :20], out[0, 0, 20:21].expand(20, -1))


def test_snap_dg_takes_a_line_fill_where_its_logit_says_so():
    import dataclasses

    from depthcli.fills import line_channels
    from depthcli.fills import pyramid_fill
    from depthcli.models import DenseGenerator

    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap")
    dg = DenseGenerator(config)
    sparse = torch.zeros(1, 1, 16, 24)
    sparse[:, :, ::4, ::5] = torch.rand(1, 1, 4, 5) * 20 + 5
    fill = pyramid_fill(sparse, config.num_levels)[0]
    row = line_channels(sparse, fill)[0][:, :1]
    assert ((dg(sparse) - fill).abs() / fill).max() < 0.02  # at the start: about the fill
    with torch.no_grad():
        dg.head.snap.bias.copy_(torch.tensor([2.0, -2.0, -2.0, -2.0]))  # logits x10: all weight on the row's linear fill
    torch.testing.assert_close(dg(sparse), row)
    assert not torch.allclose(row, fill)
