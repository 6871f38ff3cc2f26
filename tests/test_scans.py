"""DG fitted to LiDAR scans alone: ring segmentation, held-out splits, the train-dg command."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.inference import load_model
from depthcli.train.scans import ScanConfig, Scan, load_scan, scan_rings, split_scan
from depthcli.weights import read_checkpoint, read_sidecar
from depthcli.io import write_kitti_depth
from tests.helpers import HEIGHT, WIDTH, make_eigen, make_val_selection


def _turns(lasers: int, points: int, start: float, stop: float) -> np.ndarray:
    """A scan in firing order: each laser sweeps the azimuth from start to stop."""
    azimuth = np.tile(np.linspace(start, stop, points), lasers)
    return np.column_stack([np.cos(azimuth), np.sin(azimuth), np.zeros_like(azimuth)]) * 10


def test_rings_of_full_turns_and_of_windowed_scans():
    full = _turns(4, 500, np.pi - 0.01, -np.pi + 0.01)  # clockwise, as KITTI's HDL-64E stores it
    assert scan_rings(full).max() + 1 == 4
    window = _turns(64, 200, -0.8, 0.8)  # the +-47 deg window depthmt synth casts
    rings = scan_rings(window)
    assert rings.max() + 1 == 64 and (np.bincount(rings) == 200).all()
    with_gaps = np.delete(window, np.arange(10, 60), axis=0)  # missing returns skip ahead, no new ring
    assert scan_rings(with_gaps).max() + 1 == 64


def test_split_scan_gives_disjoint_input_and_held_out_returns():
    rng = np.random.default_rng(0)
    height, width = 64, 128
    pixel = rng.choice(height * width, 3000, replace=False)
    scan = Scan((height, width), pixel, rng.uniform(2, 50, 3000).astype(np.float32), rng.integers(0, 16, 3000))
    cfg = ScanConfig(out="unused", crop_hw=(32, 64), crop_band=64, ring_steps=(2,), full_rings=1.0)
    source, target = split_scan(scan, cfg, rng)
    dense_source, all_returns = split_scan(scan, cfg, rng, lambda s, cut: np.full((32, 64), 9.0, np.float32))
    assert (dense_source == 9.0).all() and (all_returns > 0).sum() > (target > 0).sum()
    annotated = np.full((height, width), 12.0, np.float32)  # every pixel annotated
    part, rest = split_scan(scan, cfg, rng, accumulated=annotated)
    assert not ((part > 0) & (rest > 0)).any() and ((part > 0) | (rest > 0)).all()  # disjoint, covering the crop
    assert 0.03 < (part > 0).mean() < 0.55  # a random 5-50 % of the annotated pixels


def test_load_scan_projects_like_the_eigen_ground_truth(tmp_path):
    from depthcli.eigen import index_eigen, read_eigen_gt, read_eigen_list

    split = make_eigen(tmp_path / "raw")
    item = index_eigen(read_eigen_list(split), tmp_path / "raw")[0][0]
    gt = read_eigen_gt(item, tmp_path / "raw")
    scan = load_scan(item.velodyne, tmp_path / "raw" / item.frame.date)
    image = np.zeros(scan.shape[0] * scan.shape[1], np.float32)
    image[scan.pixel] = scan.depth_m
    np.testing.assert_array_equal(image.reshape(scan.shape), gt)


def test_train_dg_on_scans_writes_a_model_that_completes(tmp_path, tiny_weights, monkeypatch):
    raw = tmp_path / "raw"
    make_eigen(raw, frames=((1, 5), (1, 6), (2, 7)))
    make_val_selection(tmp_path / "val", count=1)
    val = tmp_path / "val" / "depth_selection" / "val_selection_cropped"
    gt_dir = tmp_path / "kitti" / "data_depth_annotated" / "train" / "2011_09_26_drive_0001_sync" / "proj_depth"
    (gt_dir / "groundtruth" / "image_02").mkdir(parents=True)
    write_kitti_depth(gt_dir / "groundtruth" / "image_02" / "0000000005.png", np.full((HEIGHT, WIDTH), 9.0))
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(raw), "--annotated", str(tmp_path / "kitti"),
                                       "--out", str(tmp_path / "run"),
                                       "--weights", str(tiny_weights), "--steps", "6", "-b", "2", "--crop", "16x32",
                                       "--ring-steps", "1,2", "--val-dir", str(val), "--val-every", "3",
                                       "--annotated-target", "0.7", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert "3 scans (1 with annotated depth)" in result.output and "val step 6: val_selection_cropped RMSE" in result.output
    predictor = load_model(str(tmp_path / "run" / "final.pt"), "cpu", "fp32")
    assert predictor.config.dg_input == "fill"
    meta = read_checkpoint(tmp_path / "run" / "final.pt", read_sidecar(tmp_path / "run" / "final.pt"))["meta"]
    assert meta["scan_training"]["annotated_target"] == 0.7
    sparse = np.zeros((16, 32), np.float32)
    sparse[::4, ::3] = 7.0
    dense = predictor.complete([sparse])[0]
    assert dense.shape == (16, 32) and (dense > 0).all()
    trained = read_checkpoint(tmp_path / "run" / "final.pt", read_sidecar(tmp_path / "run" / "final.pt"))["model"]
    start = read_checkpoint(tiny_weights, read_sidecar(tiny_weights))["model"]
    sg = [k for k in start if k.startswith("sg.")]
    assert sg and all(torch.equal(trained[k], start[k]) for k in sg)  # SG is copied unchanged
    # the gated design, from the fill DG just trained: its inner layers carry over, input and head start new
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(raw), "--out", str(tmp_path / "gate"), "--weights",
                                       str(tmp_path / "run" / "final.pt"), "--steps", "2", "-b", "2", "--crop", "16x32",
                                       "--dg-input", "gate", "--loss", "l1", "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    gated = read_checkpoint(tmp_path / "gate" / "final.pt", read_sidecar(tmp_path / "gate" / "final.pt"))
    assert gated["config"]["dg_input"] == "gate"
    inner = [k for k in trained if k.startswith("dg.up.")]
    assert inner and all(gated["model"][k].shape == trained[k].shape for k in inner)
    # a snap DG with its choice taught directly: the loop runs snap_parts and the choice loss
    from depthcli.train import scans as scans_module

    choices = []
    scored = scans_module.choice_loss
    monkeypatch.setattr(scans_module, "choice_loss", lambda *args: choices.append(args) or scored(*args))
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(raw), "--out", str(tmp_path / "snap"), "--weights",
                                       str(tmp_path / "run" / "final.pt"), "--steps", "2", "-b", "2", "--crop", "16x32",
                                       "--dg-input", "snap", "--choice-weight", "0.5", "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    snap = read_checkpoint(tmp_path / "snap" / "final.pt", read_sidecar(tmp_path / "snap" / "final.pt"))
    assert snap["config"]["dg_input"] == "snap" and snap["meta"]["scan_training"]["choice_weight"] == 0.5
    assert len(choices) == 2 and choices[0][0].shape[1] == 5  # every step scored the choice among 5 candidates
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path), "--out", str(tmp_path / "r2"),
                                       "--weights", str(tiny_weights)])
    assert result.exit_code == 2 and "no scans found" in result.output



@pytest.mark.parametrize("dg_input", ["lines", "snap"])
def test_a_fill_dg_becomes_a_lines_or_snap_dg_that_answers_the_same(tmp_path, tiny_config, dg_input):
    import dataclasses

    from depthcli.fills import pyramid_fill
    from depthcli.models import DepthModel
    from depthcli.train.scans import fill_model
    from depthcli.weights import save_checkpoint

    config = dataclasses.replace(tiny_config, dg_input="fill")
    torch.manual_seed(3)
    fill = DepthModel(config).eval()
    with torch.no_grad():  # a trained-looking residual, so that "the same answer" means something
        fill.dg.head.conv.weight.normal_(0.0, 0.05)
    save_checkpoint(tmp_path / "fill.pt", config, fill.state_dict(), meta={})
    assert fill_model(str(tmp_path / "fill.pt"))[0].config.dg_input == "fill"  # by default the design stays
    lines, _ = fill_model(str(tmp_path / "fill.pt"), dg_input)
    lines.eval()
    assert lines.config.dg_input == dg_input
    sparse = torch.zeros(1, 1, 32, 64)
    sparse[:, :, ::3, ::2] = torch.rand(1, 1, 11, 32) * 30 + 3
    with torch.no_grad():
        before, after = fill.dg(sparse), lines.dg(sparse)
    assert (before - pyramid_fill(sparse, config.num_levels)[0]).abs().max() > 0.1
    assert lines.dg.down[0].body[0][0].weight[:, 4:].abs().sum() == 0  # the new channels start silent
    if dg_input == "lines":
        torch.testing.assert_close(after, before)
    else:
        assert ((after - before).abs() / before).mean() < 0.005  # the snaps start at ~0.25 % each


def test_sg_answers_are_computed_once_per_frame_and_the_cache_is_bounded(tmp_path, tiny_model, monkeypatch):
    from depthcli.train import scans as scans_module
    from tests.helpers import write_rgb_png

    calls = []
    hook = tiny_model.sg.register_forward_hook(lambda module, args, out: calls.append(out.shape))
    monkeypatch.setattr(scans_module, "SG_CACHE_FRAMES", 2)
    frames = [Scan((HEIGHT, WIDTH), np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.int64),
                   rgb=tmp_path / f"{i}.png") for i in range(3)]
    for i, frame in enumerate(frames):
        write_rgb_png(frame.rgb, HEIGHT, WIDTH, seed=i)
    dense = scans_module.sg_input(tiny_model, torch.device("cpu"))
    cut = (slice(0, 8), slice(0, 16))
    try:
        first = dense(frames[0], cut)
        np.testing.assert_array_equal(dense(frames[0], cut), first)  # the same frame: no second SG run
        assert len(calls) == 1 and first.shape == (8, 16) and first.dtype == np.float32
        dense(frames[1], cut), dense(frames[2], cut)  # a third frame pushes the oldest (frame 0) out
        assert len(calls) == 3
        dense(frames[2], cut), dense(frames[0], cut)
        assert len(calls) == 4
    finally:
        hook.remove()


def test_scan_loss_scores_held_out_returns_and_the_input_kept():
    from depthcli.train.scans import scan_loss

    source = torch.zeros(1, 1, 2, 4)
    source[0, 0, 0, 0] = 10.0
    target = torch.zeros(1, 1, 2, 4)
    target[0, 0, 1, :2] = 20.0
    dense = torch.full((1, 1, 2, 4), 20.0)
    dense[0, 0, 1, 0] = 23.0  # held-out errors 3 m and 0 m; 10 m off at the input's return
    assert torch.isclose(scan_loss(dense, source, target, 0.0, "l1"), torch.tensor(1.5))
    rmse = (4.5 + 1e-6) ** 0.5
    assert torch.isclose(scan_loss(dense, source, target, 0.0, "l1+rmse"), torch.tensor(1.5 + rmse))
    assert torch.isclose(scan_loss(dense, source, target, 0.1, "l1"), torch.tensor(1.5 + 1.0))
    dense_input = torch.full_like(source, 5.0)  # SG's output: every pixel set, none of them a measurement
    assert torch.isclose(scan_loss(dense, dense_input, target, 0.1, "l1"), torch.tensor(1.5))
    batch = scan_loss(dense.repeat(2, 1, 1, 1), torch.cat([source, dense_input]), target.repeat(2, 1, 1, 1), 0.1, "l1")
    assert torch.isclose(batch, torch.tensor(1.5 + 1.0))  # only the sparse sample's return counts as given
    assert scan_loss(dense, source, torch.zeros_like(target), 0.1) is None


def test_split_scan_with_every_ring_always_holds_points_out():
    scan = Scan((4, 8), np.arange(32), np.full(32, 9.0, np.float32), np.arange(32) % 4)
    cfg = ScanConfig(out="unused", crop_hw=(4, 8), crop_band=4, ring_steps=(1,), full_rings=1.0, keep_range=(0.5, 0.5))
    rng = np.random.default_rng(0)
    for _ in range(20):
        source, target = split_scan(scan, cfg, rng)
        assert (target > 0).any() and (source > 0).sum() < 32


def test_dense_samples_target_the_returns_or_the_input_itself(tmp_path):
    from depthcli.train.scans import draw_pair

    rng = np.random.default_rng(0)
    scan = Scan((32, 64), rng.choice(32 * 64, 300, replace=False), rng.uniform(2, 50, 300).astype(np.float32),
                rng.integers(0, 8, 300), rgb=tmp_path / "frame.png")
    sg = lambda s, cut: np.full((16, 32), 9.0, np.float32)  # noqa: E731 (SG's dense answer on the crop)
    for target_kind in ("returns", "input"):
        cfg = ScanConfig(out="unused", crop_hw=(16, 32), crop_band=32, dense_fraction=1.0, dense_target=target_kind)
        source, target = draw_pair(scan, cfg, rng, sg, {})
        assert (source == 9.0).all()
        if target_kind == "input":
            np.testing.assert_array_equal(target, source)  # DG learns to pass a dense input through
        else:
            assert 0 < (target > 0).sum() < target.size and set(np.unique(target[target > 0])) <= set(scan.depth_m)


def test_annotated_frames_score_scan_splits_between_the_rings_too(tmp_path):
    from depthcli.train.scans import draw_pair

    rng = np.random.default_rng(0)
    height, width = 32, 64
    rows = np.arange(0, height, 4)  # a ring every 4th row: 3 rows of 4 have no return
    pixel = (rows[:, None] * width + np.arange(width)[None, :]).ravel()
    scan = Scan((height, width), pixel, np.full(pixel.size, 10.0, np.float32), np.repeat(np.arange(rows.size), width),
                annotated=tmp_path / "gt.png")
    ground_truth = np.full((height, width), 12.0, np.float32)
    write_kitti_depth(scan.annotated, ground_truth)
    base = dict(out="unused", crop_hw=(16, 32), crop_band=32, ring_steps=(2,), dense_fraction=0.0, accumulated_fraction=0.0)
    source, target = draw_pair(scan, ScanConfig(**base, annotated_target=1.0), rng, None, {})
    measured = source > 0
    assert measured.any() and not (measured & (target > 0)).any()  # the input is never its own target
    assert (target[~measured] == 12.0).all()  # every other pixel is scored, between the rings too
    source, target = draw_pair(scan, ScanConfig(**base, annotated_target=0.0), rng, None, {})
    assert set(np.unique(target)) <= {0.0, 10.0}  # held-out returns only: nothing between the rings


def test_choice_loss_teaches_a_snap_dg_to_take_the_exact_line_fill(tiny_config):
    import dataclasses

    from depthcli.models import DenseGenerator
    from depthcli.train.scans import choice_loss

    candidates = torch.tensor([10.0, 10.5, 12.0, 9.0, 20.0]).view(1, 5, 1, 1)
    target, sparse_input = torch.full((1, 1, 1, 1), 10.5), torch.zeros(1, 1, 1, 1)
    towards = torch.tensor([0.0, 5.0, 0.0, 0.0, 0.0]).view(1, 5, 1, 1)  # logits on the exact candidate
    away = torch.tensor([0.0, 0.0, 0.0, 0.0, 5.0]).view(1, 5, 1, 1)
    assert choice_loss(candidates, towards, sparse_input, target) < choice_loss(candidates, away, sparse_input, target)
    assert choice_loss(candidates, away, torch.ones(1, 1, 1, 1), target) is None  # a dense input has no choice
    # a slanted plane, every 2nd column measured: the row's linear fill is exact, the other candidates are not
    torch.manual_seed(0)
    dg = DenseGenerator(dataclasses.replace(tiny_config, dg_input="snap"))
    depth = (5.0 + 4.0 * torch.arange(16.0).view(16, 1) + 1.0 * torch.arange(24.0)).expand(2, 1, 16, 24)
    source = torch.where(torch.arange(24) % 2 == 0, depth, torch.zeros_like(depth))
    target = torch.where(source > 0, torch.zeros_like(depth), depth)
    optimiser = torch.optim.Adam(dg.snap.parameters(), lr=1e-2)
    for _ in range(60):
        _, candidates, logits = dg.snap_parts(source)
        loss = choice_loss(candidates, logits, source, target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    weights = torch.softmax(dg.snap_parts(source)[2], dim=1).permute(1, 0, 2, 3)
    inside = (target[:, 0] > 0) & (torch.arange(24) < 23)  # the last column has no return after it
    mean = weights[:, inside].mean(dim=1)  # residual answer, row, row nearest, column, column nearest
    assert mean.argmax() == 1 and mean[1] > 0.25  # the row's linear fill, from ~0.25 % at the start
