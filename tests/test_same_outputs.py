"""The fast layers answer what the straightforward ones did: max relative difference <= 1e-4 in fp32.

The reference is the code as it was before the layout work (commit e9f808a): decoder skip
connections and the heads' inputs concatenated, one convolution per head, the fills of
``reference_fills`` (a copy of that commit's ``depthcli/fills.py``), the trunk input built with
``torch.cat``. It runs on the same modules and weights, so the state dict is the same by
construction; the fast path is checked both as a plain ``nn.Module`` and as the inference
wrapper prepares it (BatchNorm folded, channels_last).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from depthcli import io
from depthcli.config import PRESETS
from depthcli.inference import DepthPredictor, load_model
from depthcli.models import SNAP_LOGIT_SCALE, DepthModel, Encoded

from . import reference_fills as ref

MAX_REL = 1e-4
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def ref_features(trunk, x: torch.Tensor) -> torch.Tensor:
    """The trunk with every skip connection and the head input concatenated."""
    skips, y = [], x
    for layer in trunk.down:
        y = layer(y)
        skips.append(y)
    y = skips.pop()
    for layer in trunk.up:
        y = layer(torch.cat([trunk.upsample(y), skips.pop()], dim=1))
    return torch.cat([trunk.upsample(y), x], dim=1)


def ref_encode(dg, sparse: torch.Tensor) -> Encoded:
    """The three DG input encoders, from the reference fills, built with ``torch.cat``."""
    if dg.dg_input == "sparse":
        return Encoded(sparse / dg.encoder.max_depth_m, sparse, None, None)
    max_depth_m = dg.encoder.max_depth_m
    fill, level = ref.pyramid_fill(sparse, dg.encoder.levels)
    lines = ref.rowcol_fill(sparse)
    lines = torch.where(lines > 0, lines, fill)
    x = torch.cat([fill / max_depth_m, lines / max_depth_m, (sparse > 0).float(), level], dim=1)
    if dg.dg_input == "fill":
        return Encoded(x, sparse, fill, None)
    depths, spans = ref.line_channels(sparse, fill)
    return Encoded(torch.cat([x, depths / max_depth_m, spans], dim=1), sparse, fill, depths)


def ref_bounded(depth, encoded, head):
    fill = encoded.fill
    limited = torch.minimum(depth.clamp(min=head.min_depth_m), fill.clamp(min=head.max_depth_m))
    return ref.carry_up(limited, encoded.sparse, fill.clamp(min=head.min_depth_m), 16, head.above_widen)


def ref_dg(dg, sparse: torch.Tensor) -> torch.Tensor:
    encoded = ref_encode(dg, sparse)
    features = ref_features(dg, encoded.x)
    head = dg.head
    if dg.dg_input == "sparse":
        return head.min_depth_m + (head.max_depth_m - head.min_depth_m) * torch.sigmoid(head.conv(features))
    residual = head.conv(features) * head.max_depth_m * 0.1
    if dg.dg_input == "fill":
        return ref_bounded(encoded.fill + residual, encoded, head)
    logits = head.snap(features) * SNAP_LOGIT_SCALE
    logits = torch.cat([torch.zeros_like(logits[:, :1]), logits], dim=1)
    candidates = torch.cat([encoded.fill + residual, encoded.lines], dim=1)
    blend = (torch.softmax(logits, dim=1) * candidates).sum(dim=1, keepdim=True)
    return ref_bounded(blend, encoded, head)


def ref_sg(sg, rgb: torch.Tensor) -> torch.Tensor:
    head = sg.head
    unit = torch.sigmoid(head.conv(ref_features(sg, rgb * 2.0 - 1.0)))
    return head.min_depth_m + (head.max_depth_m - head.min_depth_m) * unit


def max_rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(((a - b).abs() / b.abs().clamp(min=1e-3)).max())


def scan_like(batch: int, height: int, width: int, seed: int) -> torch.Tensor:
    """Rings of returns with gaps, some past 80 m, a few lone returns above the rings."""
    g = torch.Generator().manual_seed(seed)
    sparse = torch.zeros(batch, 1, height, width)
    rings = sparse[:, :, height // 3::2]
    rings.copy_((torch.rand(rings.shape, generator=g) * 90 + 2) * (torch.rand(rings.shape, generator=g) < 0.7))
    sparse[:, :, 2, width // 3] = 20.0
    return sparse


def randomised(config) -> DepthModel:
    torch.manual_seed(1)
    model = DepthModel(config)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.3, 0.3)
                module.running_var.uniform_(0.5, 2.0)
        for head_param in model.dg.head.parameters():  # a trained head: residual and snaps open
            head_param.normal_(0.0, 0.05)
    return model.eval()


@pytest.mark.parametrize("dg_input", ["sparse", "fill", "snap"])
def test_fast_layers_match_the_straightforward_ones(dg_input):
    model = randomised(dataclasses.replace(PRESETS["tiny"], dg_input=dg_input))
    sparse = scan_like(2, 32, 48, seed=3)
    rgb = torch.rand(2, 3, 32, 48, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        assert max_rel(model.complete(sparse), ref_dg(model.dg, sparse)) <= MAX_REL
        assert max_rel(model.estimate(rgb), ref_dg(model.dg, ref_sg(model.sg, rgb))) <= MAX_REL
        predictor = DepthPredictor(model, device="cpu", precision="fp32")  # folded, channels_last
        with torch.inference_mode():
            prepared = predictor.model.complete(sparse.contiguous(memory_format=torch.channels_last))
        assert max_rel(prepared, ref_dg(model.dg, sparse)) <= MAX_REL


@pytest.mark.parametrize("fill", ["pyramid", "rowcol", "line_channels"])
def test_the_fills_match_their_reference(fill):
    sparse = scan_like(2, 64, 96, seed=7)
    if fill == "pyramid":
        from depthcli.fills import pyramid_fill
        for new, old in zip(pyramid_fill(sparse, 4), ref.pyramid_fill(sparse, 4)):
            assert max_rel(new, old) <= MAX_REL
    elif fill == "rowcol":
        from depthcli.fills import rowcol_fill
        assert torch.equal(rowcol_fill(sparse), ref.rowcol_fill(sparse))
    elif fill == "line_channels":
        from depthcli.fills import line_channels
        fallback = ref.pyramid_fill(sparse, 4)[0]
        for new, old in zip(line_channels(sparse, fallback), ref.line_channels(sparse, fallback)):
            assert torch.equal(new, old)


@pytest.mark.skipif(not (EXAMPLES / "velodyne_raw").is_dir(), reason="examples/ is not part of an installed package")
def test_the_default_weights_answer_as_before_on_a_real_scan_and_frame():
    """The shipped default, as the predictor prepares it, against the reference on the unprepared model."""
    predictor = load_model(None, device="cpu", precision="fp32")
    model = DepthModel(predictor.config)
    from depthcli.weights import load_resolved
    model.load_state_dict(load_resolved(None)[1])
    model.eval()
    frame = sorted((EXAMPLES / "velodyne_raw").glob("*.png"))[0]
    sparse = io.read_kitti_depth(frame)
    rgb = io.read_rgb(EXAMPLES / "rgb" / frame.name)
    stride = predictor.config.stride
    height, width = (np.array(sparse.shape) // stride) * stride  # a crop at the stride, no padding to compare
    sparse_t = torch.from_numpy(sparse[:height, :width].copy())[None, None]
    rgb_t = torch.from_numpy(rgb[:height, :width].copy()).permute(2, 0, 1)[None].float() / 255.0
    with torch.inference_mode():
        want_complete = ref_dg(model.dg, sparse_t)
        got_complete = predictor.model.complete(sparse_t.contiguous(memory_format=torch.channels_last))
        assert max_rel(got_complete, want_complete) <= MAX_REL
        want_estimate = ref_dg(model.dg, ref_sg(model.sg, rgb_t))
        got_estimate = predictor.model.estimate(rgb_t.contiguous(memory_format=torch.channels_last))
        assert max_rel(got_estimate, want_estimate) <= MAX_REL


@pytest.mark.parametrize("dg_input", ["sparse", "fill", "snap"])
def test_dg_on_a_dense_input_skips_the_fills_bit_for_bit(dg_input):
    """SG's answer has a depth at every pixel: there each fill is the input itself, so `estimate` skips them."""
    model = randomised(dataclasses.replace(PRESETS["tiny"], dg_input=dg_input))
    g = torch.Generator().manual_seed(11)
    depth = torch.rand(2, 1, 32, 48, generator=g) * 90 + 0.001  # > 0 everywhere, some past the 80 m bound
    rgb = torch.rand(2, 3, 32, 48, generator=g)
    with torch.no_grad():
        assert torch.equal(model.dg(depth, dense=True), model.dg(depth))
        assert torch.equal(model.estimate(rgb), model.dg(model.sg(rgb)))
        predictor = DepthPredictor(model, device="cpu", precision="fp32")  # folded, channels_last
        with torch.inference_mode():
            depth_cl = depth.contiguous(memory_format=torch.channels_last)
            assert torch.equal(predictor.model.dg(depth_cl, dense=True), predictor.model.dg(depth_cl))
