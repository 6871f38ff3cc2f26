"""DG's learned fill choice on depth denser than a scan: its inputs, where it applies, train-dg --fill-choice."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.config import PRESETS, ModelConfig
from depthcli.fills import (CHOICE_CANDIDATES, CHOICE_FEATURES, choice_inputs, chosen_fill, classical_fills,
                            line_blend, median_fill, nearest_return, row_fills)
from depthcli.io import write_kitti_depth
from depthcli.models import DepthModel, FillChoice
from depthcli.weights import read_checkpoint, read_sidecar, save_checkpoint
from tests.helpers import HEIGHT, WIDTH, drive_name, make_eigen, make_val_selection


def _denser(seed: int = 0, share: float = 0.3, height: int = 32, width: int = 64) -> torch.Tensor:
    """A random ``share`` of a two-plane scene (a near box on a far wall): depth denser than a scan."""
    rng = np.random.default_rng(seed)
    truth = np.full((height, width), 30.0, np.float32)
    truth[8:24, 20:40] = 8.0
    keep = rng.random(truth.shape) < share
    return torch.from_numpy(np.where(keep, truth, 0.0).astype(np.float32))[None, None]


def test_choice_inputs_are_dg_answer_and_the_classical_fills_with_their_features():
    sparse = _denser()
    dense = torch.full_like(sparse, 20.0)
    candidates, features = choice_inputs(sparse, dense)
    assert candidates.shape[1] == CHOICE_CANDIDATES and features.shape[1] == CHOICE_FEATURES
    assert torch.equal(candidates[:, 0:1], dense)
    assert torch.equal(candidates[:, 1:2], line_blend(sparse, dense))  # the same blend, from shared neighbours
    nearest = nearest_return(sparse)
    assert torch.equal(candidates[:, 2:3], torch.where(nearest > 0, nearest, dense))
    # ln(candidate / dense) within +-1, and 0 where a candidate is DG's answer
    assert features[:, :6].abs().max() <= 1.0
    assert torch.allclose(features[:, 0:1], (torch.log(candidates[:, 1:2]) - np.log(20.0)).clamp(-1, 1))
    # the 5 x 5 spread of returns: ln(30 / 8) next to the box's edge, 0 inside a plane
    spread = features[0, 9]
    assert spread[16, 20].item() == pytest.approx(np.log(30 / 8), abs=1e-5) and spread[16, 30].item() == 0.0
    share = features[0, 8]
    assert 0.15 < share.mean().item() < 0.45


def test_fill_choice_starts_with_equal_weights_and_keeps_the_returns():
    sparse = _denser(seed=1)
    dense = torch.full_like(sparse, 20.0)
    choice = FillChoice(4)
    out = choice(sparse, dense)
    candidates, _ = choice_inputs(sparse, dense)
    measured = sparse > 0
    assert torch.equal(out[measured], dense[measured])
    assert torch.allclose(out[~measured], candidates.mean(dim=1, keepdim=True)[~measured], rtol=1e-5)
    # bf16 weights (a model loaded at reduced precision): the choice still computes in fp32
    out16 = FillChoice(4).to(torch.bfloat16)(sparse, dense)
    assert out16.dtype == torch.float32


def test_the_choice_replaces_the_median_fill_on_denser_depth_only():
    torch.manual_seed(0)
    choice = FillChoice(4)
    for conv in (choice.features, choice.context, choice.weights):
        torch.nn.init.normal_(conv.weight, std=0.3)
    weights = choice.weight_list()
    denser = _denser(seed=2)
    rings = torch.zeros_like(denser)
    rings[..., ::4, :] = 12.0  # a scan's rings: row fills only, no choice, no median
    rings[..., 8::4, 30:34] = 0.0
    maps, answer = torch.cat([denser, rings]), torch.full((2, 1, 32, 64), 20.0)
    out = classical_fills(maps, answer, choice=weights)
    with torch.no_grad():
        assert torch.allclose(out[0:1], chosen_fill(denser, row_fills(denser, answer[0:1]), weights), rtol=1e-5)
        assert not torch.allclose(out[0:1], median_fill(denser, row_fills(denser, answer[0:1])), rtol=1e-3)
    assert torch.equal(out[1:2], classical_fills(rings, answer[1:2]))  # without a choice, the same
    assert torch.allclose(classical_fills(maps, answer, skip_unused=True, choice=weights), out)


def test_a_model_with_a_fill_choice_completes_denser_depth_with_it(tmp_path):
    from depthcli.inference import load_model

    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap", dg_choice=4)
    torch.manual_seed(0)
    model = DepthModel(config)
    torch.nn.init.normal_(model.dg.choice.weights.weight, std=0.5)
    save_checkpoint(tmp_path / "w.pt", config, model.state_dict())
    predictor = load_model(str(tmp_path / "w.pt"), "cpu", "fp32")
    sparse = _denser(seed=3, height=HEIGHT, width=WIDTH)[0, 0].numpy()
    plain = predictor.complete([sparse], bracket=False, keep_input=False)[0]
    out = predictor.complete([sparse])[0]
    answer = row_fills(torch.from_numpy(sparse)[None, None], torch.from_numpy(plain)[None, None])
    expected = chosen_fill(torch.from_numpy(sparse)[None, None], answer, model.dg.choice.weight_list())
    np.testing.assert_allclose(out, expected[0, 0].detach().numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="dg_choice"):
        ModelConfig(dg_choice=-1)
    # dg_choice_median: the median fill's share beside the choice; the returns stay as measured
    median = median_fill(torch.from_numpy(sparse)[None, None], answer)[0, 0].numpy()
    for share in (0.5, 1.0):
        save_checkpoint(tmp_path / "m.pt", dataclasses.replace(config, dg_choice_median=share), model.state_dict())
        blended = load_model(str(tmp_path / "m.pt"), "cpu", "fp32").complete([sparse])[0]
        hole = sparse <= 0
        np.testing.assert_allclose(blended[hole], ((1 - share) * out + share * median)[hole], rtol=1e-5, atol=1e-4)
        np.testing.assert_array_equal(blended[~hole], sparse[~hole])
    rings = np.zeros_like(sparse)
    rings[::4] = 12.0  # a scan's rings never reach the denser-depth fill: the same answer
    np.testing.assert_array_equal(load_model(str(tmp_path / "m.pt"), "cpu", "fp32").complete([rings])[0],
                                  predictor.complete([rings])[0])
    with pytest.raises(ValueError, match="dg_choice_median"):
        ModelConfig(dg_choice_median=1.5)


def _annotated_tree(root, value: float) -> None:
    """A raw tree with two frames and the annotated depth of both (every pixel ``value`` m) beside it."""
    make_eigen(root / "kitti_raw", frames=((1, 5), (1, 6)))
    gt_dir = root / "kitti" / "data_depth_annotated" / "train" / drive_name(1) / "proj_depth" / "groundtruth" / "image_02"
    gt_dir.mkdir(parents=True)
    for frame in (5, 6):
        write_kitti_depth(gt_dir / f"{frame:010d}.png", np.full((HEIGHT, WIDTH), value, np.float32))


def test_train_dg_fill_choice_trains_the_choice_alone(tmp_path):
    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap")
    torch.manual_seed(0)
    start = DepthModel(config).state_dict()
    save_checkpoint(tmp_path / "snap.pt", config, start)
    _annotated_tree(tmp_path / "tree", 9.0)
    make_val_selection(tmp_path / "val", count=1)
    val = tmp_path / "val" / "depth_selection" / "val_selection_cropped"
    run = tmp_path / "run"
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path / "tree" / "kitti_raw"), "--annotated",
                                       str(tmp_path / "tree" / "kitti"), "--weights", str(tmp_path / "snap.pt"), "--fill-choice", "denser",
                                       "--steps", "4", "-b", "2", "--crop", "16x32", "--lr", "1e-2", "--val-dir", str(val),
                                       "--val-every", "4", "--out", str(run), "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert "val step 4: val_selection_cropped RMSE" in result.output
    trained = read_checkpoint(run / "final.pt", read_sidecar(run / "final.pt"))
    assert trained["config"]["dg_choice"] == 12
    assert all(torch.equal(trained["model"][k], start[k]) for k in start)  # SG and DG, BatchNorm statistics too
    choice = [k for k in trained["model"] if k.startswith("dg.choice.")]
    assert len(choice) == 6 and trained["model"]["dg.choice.weights.weight"].abs().sum() > 0  # it stepped
    # again from the result: its choice continues (no new one)
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path / "tree" / "kitti_raw"), "--annotated",
                                       str(tmp_path / "tree" / "kitti"), "--weights", str(run / "final.pt"),
                                       "--fill-choice", "denser", "--steps", "1", "-b", "1", "--crop", "16x32",
                                       "--out", str(tmp_path / "again"), "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    again = read_checkpoint(tmp_path / "again" / "final.pt", read_sidecar(tmp_path / "again" / "final.pt"))["model"]
    assert not torch.equal(again["dg.choice.weights.weight"], trained["model"]["dg.choice.weights.weight"])


def test_train_dg_fill_choice_without_annotated_depth_is_refused_before_any_work(tmp_path, tiny_weights):
    make_eigen(tmp_path / "raw")
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path / "raw"), "--weights", str(tiny_weights),
                                       "--fill-choice", "denser", "--out", str(tmp_path / "run")])
    assert result.exit_code == 2 and "--fill-choice denser trains on annotated depth" in result.output
    assert not (tmp_path / "run").exists()


def test_each_scan_takes_the_annotated_depth_of_its_own_tree(tmp_path):
    """Trees that name their drives alike (as `depthmt synth` does): a scan's frame is looked up in its own tree first."""
    from depthcli.train.scans import load_scans

    _annotated_tree(tmp_path / "a", 5.0)
    _annotated_tree(tmp_path / "b", 7.0)
    roots = (tmp_path / "a" / "kitti", tmp_path / "b" / "kitti")
    for tree in ("a", "b"):
        scans = load_scans((tmp_path / tree / "kitti_raw",), roots)
        assert len(scans) == 2 and all(tmp_path / tree / "kitti" in s.annotated.parents for s in scans)


def test_annotated_depth_of_another_size_than_its_scan_is_refused_naming_the_file(tmp_path):
    from depthcli.errors import DataError
    from depthcli.train.scans import Scan, ScanConfig, draw_pair

    scan = Scan((32, 64), np.arange(64), np.full(64, 10.0, np.float32), np.zeros(64, int), annotated=tmp_path / "gt.png")
    write_kitti_depth(scan.annotated, np.full((40, 64), 12.0, np.float32))  # another tree's frame
    cfg = ScanConfig(out="unused", crop_hw=(16, 32), crop_band=32, accumulated_fraction=1.0)
    with pytest.raises(DataError, match=r"gt\.png: annotated depth is 40x64 but its scan's image is 32x64"):
        draw_pair(scan, cfg, np.random.default_rng(0), None, {})


def _thinned(seed: int = 4, height: int = 32, width: int = 64) -> torch.Tensor:
    """A random fifth of a scan's rings (every 4th row a ring): a random subset of a scan."""
    rng = np.random.default_rng(seed)
    rings = np.zeros((height, width), np.float32)
    rings[1::4, ::2] = np.where(rng.random((height // 4, width // 2)) < 0.2, rng.uniform(20, 21, (height // 4, width // 2)), 0)
    return torch.from_numpy(rings)[None, None]


def test_the_ring_choice_applies_to_random_subsets_of_a_scan_only():
    from depthcli.fills import thinned_rings

    torch.manual_seed(1)
    ring = FillChoice(4)
    torch.nn.init.normal_(ring.weights.weight, std=0.5)
    weights = ring.weight_list()
    thinned, denser = _thinned(), _denser(seed=5)
    assert thinned_rings(torch.cat([thinned, denser])).tolist() == [True, False]
    maps, answer = torch.cat([thinned, denser]), torch.full((2, 1, 32, 64), 20.0)
    with torch.no_grad():
        out = classical_fills(maps, answer, ring_choice=weights)
        assert torch.allclose(out[0:1], chosen_fill(thinned, row_fills(thinned, answer[0:1]), weights), rtol=1e-5)
        assert not torch.allclose(out[0:1], row_fills(thinned, answer[0:1]), rtol=1e-3)
        assert torch.allclose(out[1:2], classical_fills(denser, answer[1:2]), rtol=1e-6)  # denser depth: the median


def test_train_dg_fill_choice_rings_trains_that_choice_alone_on_held_out_returns(tmp_path):
    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap")
    torch.manual_seed(0)
    start = DepthModel(config).state_dict()
    save_checkpoint(tmp_path / "snap.pt", config, start)
    make_eigen(tmp_path / "raw", frames=((1, 5), (1, 6)))  # scans only, no ground truth
    run = tmp_path / "run"
    result = CliRunner().invoke(main, ["train-dg", "--scans", str(tmp_path / "raw"), "--weights", str(tmp_path / "snap.pt"),
                                       "--fill-choice", "rings", "--steps", "3", "-b", "2", "--crop", "16x32",
                                       "--lr", "1e-2", "--out", str(run), "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    trained = read_checkpoint(run / "final.pt", read_sidecar(run / "final.pt"))
    assert trained["config"]["dg_ring_choice"] == 12 and trained["config"]["dg_choice"] == 0
    assert all(torch.equal(trained["model"][k], start[k]) for k in start)
    assert trained["model"]["dg.ring_choice.weights.weight"].abs().sum() > 0


@pytest.mark.parametrize("fields, message", [({"fill_choice": "sometimes"}, "fill-choice must be one of"),
                                             ({"ring_keep": [0.5, 1.0]}, "ring_keep must be")])
def test_fill_choice_options_are_checked_in_one_line(fields, message):
    from depthcli.errors import DataError
    from depthcli.train.scans import ScanConfig

    with pytest.raises(DataError, match=message):
        ScanConfig(out="unused", **fields)


@pytest.mark.parametrize("kind, lidar", [("coarse", "vlp-16"), ("fine", "os1-128")])
def test_train_dg_whole_scan_choices_train_that_choice_alone_on_their_lidars_scans(tmp_path, kind, lidar):
    """--fill-choice coarse / fine: a VLP-16 / OS1-128 tree of depthmt synth (scans and annotated depth) trains
    DG's coarse-ring / fine-ring choice and nothing else; scans of another LiDAR (a HDL-64E's) are refused in
    one line, before any run folder."""
    from depthcli.synth import generate

    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap")
    torch.manual_seed(0)
    start = DepthModel(config).state_dict()
    save_checkpoint(tmp_path / "snap.pt", config, start)
    generate(tmp_path / "sim", scenes=1, frames=2, seed=5, layout="kitti", workers=1, preview=False, lidar=lidar)
    args = ["train-dg", "--weights", str(tmp_path / "snap.pt"), "--fill-choice", kind, "--steps", "3", "-b", "2",
            "--crop", "32x64", "--lr", "1e-2", "--device", "cpu", "-q"]
    result = CliRunner().invoke(main, args + ["--scans", str(tmp_path / "sim" / "kitti_raw"), "--annotated",
                                              str(tmp_path / "sim" / "kitti"), "--out", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    trained = read_checkpoint(tmp_path / "run" / "final.pt", read_sidecar(tmp_path / "run" / "final.pt"))
    assert trained["config"][f"dg_{kind}_choice"] == 12
    others = {"dg_choice", "dg_ring_choice", "dg_coarse_choice", "dg_fine_choice"} - {f"dg_{kind}_choice"}
    assert all(trained["config"][field] == 0 for field in others)
    assert all(torch.equal(trained["model"][k], start[k]) for k in start)  # SG and DG, BatchNorm statistics too
    assert trained["model"][f"dg.{kind}_choice.weights.weight"].abs().sum() > 0  # it stepped
    # a HDL-64E tree's scans are neither; without --annotated the option is refused as well
    _annotated_tree(tmp_path / "hdl", 9.0)
    result = CliRunner().invoke(main, args + ["--scans", str(tmp_path / "hdl" / "kitti_raw"), "--annotated",
                                              str(tmp_path / "hdl" / "kitti"), "--out", str(tmp_path / "hdl_run")])
    assert result.exit_code != 0 and "no scan under --scans is one" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "hdl_run").exists()
    result = CliRunner().invoke(main, args + ["--scans", str(tmp_path / "sim" / "kitti_raw"), "--out", str(tmp_path / "x")])
    assert result.exit_code == 2 and f"--fill-choice {kind} trains on annotated depth" in result.output
