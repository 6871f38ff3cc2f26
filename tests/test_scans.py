"""DG fitted to LiDAR scans alone: ring segmentation, held-out splits, the train-dg command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.errors import DataError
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


def test_train_dg_on_scans_writes_a_model_that_completes(tmp_path, tiny_weights):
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
    assert {p.name for p in (tmp_path / "run").iterdir()} >= {"scan_config.json", "log.jsonl", "ckpt.pt", "final.pt"}
    logged = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logged if "val" in r] == [3, 6] and logged[-1]["step"] == 6
    # the snap design, from the fill DG just trained: its tensors carry over, the new input channels silent
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(raw), "--out", str(tmp_path / "snap"), "--weights",
                                       str(tmp_path / "run" / "final.pt"), "--steps", "2", "-b", "2", "--crop", "16x32",
                                       "--dg-input", "snap", "--loss", "l1", "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    snap = read_checkpoint(tmp_path / "snap" / "final.pt", read_sidecar(tmp_path / "snap" / "final.pt"))
    assert snap["config"]["dg_input"] == "snap"
    inner = [k for k in trained if k.startswith("dg.up.")]
    assert inner and all(snap["model"][k].shape == trained[k].shape for k in inner)
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path), "--out", str(tmp_path / "r2"),
                                       "--weights", str(tiny_weights)])
    assert result.exit_code == 2 and "no scans found" in result.output



def test_a_fill_dg_becomes_a_snap_dg_that_answers_about_the_same(tmp_path, tiny_config):
    import dataclasses

    from depthcli.fills import pyramid_fill
    from depthcli.models import DepthModel
    from depthcli.train.scans import starting_model
    from depthcli.weights import save_checkpoint

    config = dataclasses.replace(tiny_config, dg_input="fill")
    torch.manual_seed(3)
    fill = DepthModel(config).eval()
    with torch.no_grad():  # a trained-looking residual, so that "the same answer" means something
        fill.dg.head.conv.weight.normal_(0.0, 0.05)
    save_checkpoint(tmp_path / "fill.pt", config, fill.state_dict(), meta={})
    assert starting_model(str(tmp_path / "fill.pt"))[0].config.dg_input == "fill"  # by default the design stays
    snap, _ = starting_model(str(tmp_path / "fill.pt"), "snap")
    snap.eval()
    assert snap.config.dg_input == "snap"
    sparse = torch.zeros(1, 1, 32, 64)
    sparse[:, :, ::3, ::2] = torch.rand(1, 1, 11, 32) * 30 + 3
    with torch.no_grad():
        before, after = fill.dg(sparse), snap.dg(sparse)
    assert (before - pyramid_fill(sparse, config.num_levels)[0]).abs().max() > 0.1
    assert snap.dg.down[0].body[0][0].weight[:, 4:].abs().sum() == 0  # the new channels start silent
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
    from depthcli.train.losses import scan_loss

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


WALL_M = 40.0


def _wall_scan(root) -> Path:
    """A KITTI raw tree with one dense scan: a laser ring on every image row, all returns on a wall at 40 m."""
    from tests.helpers import CX, CY, DATE, FX, drive_name

    make_eigen(root, frames=((1, 5),))
    columns, rows = np.arange(-20.0, WIDTH + 20.0, 0.5), np.arange(HEIGHT) + 0.5  # each ring sweeps past the image
    points = np.stack([np.full((rows.size, columns.size), WALL_M),
                       np.broadcast_to(-WALL_M * (columns[None] - CX) / FX, (rows.size, columns.size)),
                       np.broadcast_to(-WALL_M * (rows[:, None] - CY) / FX, (rows.size, columns.size)),
                       np.ones((rows.size, columns.size))], axis=-1).reshape(-1, 4)
    (root / DATE / drive_name(1) / "velodyne_points" / "data" / "0000000005.bin").write_bytes(
        points.astype(np.float32).tobytes())
    return root / DATE / drive_name(1) / "image_02" / "data" / "0000000005.png"


def test_train_dg_learns_the_scanned_depth_from_a_dense_scan(tmp_path, tiny_weights):
    """DG corrects SG's estimate towards the scan's returns: this fails if DG's optimiser does not step."""
    from depthcli.io import read_rgb

    image = read_rgb(_wall_scan(tmp_path / "raw"))
    (tmp_path / "options.json").write_text(json.dumps({"dense_fraction": 0.5, "log_every": 1}))
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path / "raw"), "--out", str(tmp_path / "run"),
                                       "--weights", str(tiny_weights), "--config", str(tmp_path / "options.json"),
                                       "--steps", "20", "-b", "2", "--crop", "16x32", "--ring-steps", "2",
                                       "--lr", "1e-2", "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    saved = json.loads((tmp_path / "run" / "scan_config.json").read_text())
    assert saved["dense_fraction"] == 0.5 and saved["steps"] == 20 and saved["lr"] == 1e-2  # file, then flags
    errors = [np.median(np.abs(load_model(str(w), "cpu", "fp32").estimate([image])[0] - WALL_M))
              for w in (tiny_weights, tmp_path / "run" / "final.pt")]
    assert errors[0] > 10.0 and errors[1] < 0.3 * errors[0], errors  # SG alone is far off the wall; DG learned it
    sparse = np.zeros((HEIGHT, WIDTH), np.float32)
    sparse[20::2] = WALL_M  # a ring split of the wall's lower half: the fill DG still completes it
    completed = load_model(str(tmp_path / "run" / "final.pt"), "cpu", "fp32").complete([sparse], keep_input=False)[0]
    assert np.median(np.abs(completed[21::2] - WALL_M)) < 0.3 * errors[0]


def test_train_dg_resumes_exactly_where_it_was_interrupted(tmp_path, tiny_weights, monkeypatch):
    from depthcli.train import scans as scans_module
    from depthcli.train.scans import train_dg_on_scans

    _wall_scan(tmp_path / "raw")
    roots, options = (tmp_path / "raw",), dict(steps=4, batch_size=2, crop_hw=(16, 32), ring_steps=(1, 2), lr=1e-2,
                                               dense_fraction=0.5, log_every=1, ckpt_every=1000)
    train_dg_on_scans(ScanConfig(out=str(tmp_path / "four"), **options), roots, str(tiny_weights), device="cpu")
    real_step = scans_module.scan_step

    def two_then_interrupt(state, cfg, step, pairs, device):
        if step == 2:
            raise KeyboardInterrupt
        return real_step(state, cfg, step, pairs, device)

    monkeypatch.setattr(scans_module, "scan_step", two_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        train_dg_on_scans(ScanConfig(out=str(tmp_path / "split"), **options), roots, str(tiny_weights), device="cpu")
    assert read_checkpoint(tmp_path / "split" / "ckpt.pt", None)["step"] == 2
    monkeypatch.setattr(scans_module, "scan_step", real_step)
    train_dg_on_scans(ScanConfig(out=str(tmp_path / "split"), **options), roots, None, device="cpu", resume="auto")
    four = read_checkpoint(tmp_path / "four" / "final.pt", None)["model"]
    split = read_checkpoint(tmp_path / "split" / "final.pt", None)["model"]
    assert four.keys() == split.keys() and all(torch.equal(four[k], split[k]) for k in four)
    logged = [json.loads(line)["step"] for line in (tmp_path / "split" / "log.jsonl").read_text().splitlines()]
    assert logged == [1, 2, 3, 4]  # each step once
    with pytest.raises(DataError, match="not one of depthmt train-dg"):
        train_dg_on_scans(ScanConfig(out=str(tmp_path / "x"), **options), roots, None, device="cpu",
                          resume=str(tiny_weights))


@pytest.mark.parametrize("fields, message", [
    ({"steps": "two"}, "steps must be an integer"),
    ({"steps": 0}, "steps must be >= 1"),
    ({"lr": -1e-3}, "lr must be > 0, got -0.001"),
    ({"dense_fraction": 1.5}, r"dense_fraction must be in \[0, 1\], got 1.5"),
    ({"crop_hw": [0, 64]}, "crop_hw must be >= 1, got 0x64"),
    ({"ring_steps": []}, "ring_steps must be a non-empty list of integers"),
    ({"full_rings": "half"}, "full_rings must be a finite number"),
    ({"keep_range": [0.9, 0.2]}, "keep_range must be"),
    ({"loss": "l2"}, "--loss must be one of"),
    ({"dg_input": "gate"}, "--dg-input must be one of fill, snap"),
    ({"choice_weight": 0.5}, "choice_weight 0.5 is no longer supported"),
    ({"step": 3}, "unknown train-dg config keys: step"),
])
def test_scan_config_refuses_wrong_types_and_ranges_in_one_line(tmp_path, fields, message):
    with pytest.raises(DataError, match=message):
        ScanConfig.from_dict({"out": "run", **fields})
    (tmp_path / "bad.json").write_text(json.dumps(fields))
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path), "--out", str(tmp_path / "run"),
                                       "--config", str(tmp_path / "bad.json")])
    assert result.exit_code == 2 and "bad.json" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_train_dg_flag_defaults_are_the_scan_config_defaults():
    from depthcli.cli.train_dg_cmd import train_dg_cmd
    from depthcli.train.scan_config import defaults

    values = {p.name: p.default for p in train_dg_cmd.params}
    dataclass = defaults()
    for name in ("steps", "batch_size", "lr", "loss", "dense_target", "annotated_target", "val_every", "seed", "dg_input"):
        assert values[name] == dataclass[name], name
    assert values["crop"] == "x".join(map(str, dataclass["crop_hw"]))
    assert values["ring_steps"] == ",".join(map(str, dataclass["ring_steps"]))
