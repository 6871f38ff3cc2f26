"""``complete``'s default fills: the row brackets for inputs that are not raw scans, the column brackets
for scans (fills.looks_like_scan)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from depthcli import complete, io
from depthcli.fills import column_bracket, completion_fills, looks_like_scan, row_bracket, row_fills, thinned_rings
from depthcli.synth import generate

VAL = "kitti/depth_selection/val_selection_cropped"


@pytest.fixture(scope="module")
def scan_and_truth(tmp_path_factory) -> tuple[np.ndarray, np.ndarray]:
    """A full-size simulated HDL-64E scan and its annotated depth (KITTI's layout, one frame)."""
    out = tmp_path_factory.mktemp("scan") / "tree"
    generate(out, scenes=1, frames=1, seed=5, layout="kitti", workers=1, preview=False)
    scan = io.read_kitti_depth(next((out / VAL / "velodyne_raw").glob("*.png")))
    truth = io.read_kitti_depth(next((out / VAL / "groundtruth_depth").glob("*.png")))
    return scan, truth


def _share(depth: np.ndarray, keep: float, seed: int = 0) -> np.ndarray:
    """A random ``keep`` share of ``depth``'s returns."""
    return np.where(np.random.default_rng(seed).random(depth.shape) < keep, depth, 0).astype(np.float32)


def _is_scan(*maps: np.ndarray) -> list[bool]:
    return looks_like_scan(torch.from_numpy(np.stack(maps))[:, None]).tolist()


def test_a_scan_looks_like_one_and_random_subsets_or_denser_depth_do_not(scan_and_truth):
    scan, truth = scan_and_truth
    assert (scan > 0).mean() > 0.02  # a real scan's coverage, not an empty frame
    assert _is_scan(scan, _share(scan, 0.5), _share(scan, 0.2), _share(truth, 0.25), _share(truth, 0.05)) == [
        True, False, False, False, False]
    assert _is_scan(np.zeros_like(scan)) == [True]  # no returns: nothing to bracket between


def test_complete_brackets_by_default_only_inputs_that_are_not_scans(scan_and_truth, tiny_weights):
    scan, _ = scan_and_truth
    half = _share(scan, 0.5)
    kwargs = dict(weights=str(tiny_weights), device="cpu")
    default = complete([scan, half], **kwargs)
    raw = complete(scan, bracket=False, keep_input=False, **kwargs)
    held = column_bracket(torch.from_numpy(scan)[None, None], torch.from_numpy(raw)[None, None])[0, 0].numpy()
    np.testing.assert_array_equal(default[0], np.where(scan > 0, scan, held))
    assert not np.array_equal(default[0], complete(scan, bracket=False, **kwargs))
    np.testing.assert_array_equal(default[1], complete(half, bracket=True, **kwargs))
    assert not np.array_equal(default[1], complete(half, bracket=False, **kwargs))


def test_whole_rings_of_any_simulated_lidar_and_no_subset_or_denser_depth(tmp_path, scan_and_truth):
    from depthcli.fills import whole_rings

    scan, truth = scan_and_truth
    generate(tmp_path, scenes=1, frames=1, seed=5, layout="kitti", workers=1, preview=False, lidar="vlp-16")
    coarse = io.read_kitti_depth(next((tmp_path / VAL / "velodyne_raw").glob("*.png")))
    maps = torch.from_numpy(np.stack([scan, coarse, _share(scan, 0.5), _share(coarse, 0.5), _share(truth, 0.25)]))
    assert looks_like_scan(maps[:, None]).tolist()[:2] == [True, False]  # the VLP-16's returns are 2-3 px apart
    assert whole_rings(maps[:, None]).tolist() == [True, True, False, False, False]
    # complete's fills: the VLP-16's scan gets the row fills, then column brackets of the longer reach
    from depthcli.fills import COARSE_RING_ROWS, COLUMN_BRACKET_ROWS, classical_fills

    pair = maps[:2, None]
    dense = torch.full_like(pair, 7.0)
    out = completion_fills(pair, dense)
    assert torch.equal(out[:1], column_bracket(pair[:1], dense[:1], rows=COLUMN_BRACKET_ROWS))
    coarse = column_bracket(pair[1:], classical_fills(pair[1:], dense[1:]), rows=COARSE_RING_ROWS)
    assert torch.equal(out[1:], coarse)
    assert not torch.equal(coarse, column_bracket(pair[1:], classical_fills(pair[1:], dense[1:])))


def test_completion_fills_decide_per_map_of_a_batch(scan_and_truth):
    scan, _ = scan_and_truth
    sparse = torch.from_numpy(np.stack([scan, _share(scan, 0.5)]))[:, None]
    dense = torch.full_like(sparse, 7.0)
    out = completion_fills(sparse, dense)
    assert torch.equal(out[0], column_bracket(sparse[:1], dense[:1])[0]) and not torch.equal(out[0], dense[0])
    assert torch.equal(out[1], row_fills(sparse[1:], dense[1:])[0]) and not torch.equal(out[1], dense[1])


def _surface(like: np.ndarray) -> np.ndarray:
    """Depth at every pixel (a slanted plane, 10-30 m): a random share of it stands for denser-than-scan depth
    (the fixture's annotated depth, from one frame, has nothing to accumulate: it lies on the scan's rings)."""
    return np.broadcast_to(np.linspace(10.0, 30.0, like.shape[1], dtype=np.float32), like.shape).copy()


def test_random_subsets_of_a_scan_are_thinned_rings_and_the_scan_or_denser_depth_are_not(scan_and_truth):
    scan, _ = scan_and_truth
    dense = _surface(scan)
    maps = torch.from_numpy(np.stack([scan, _share(scan, 0.5), _share(scan, 0.2), _share(dense, 0.25),
                                      _share(dense, 0.05), np.zeros_like(scan)]))[:, None]
    assert thinned_rings(maps).tolist() == [False, True, True, False, False, False]


def test_row_fills_reach_along_thinned_rings_only(scan_and_truth):
    scan, _ = scan_and_truth
    for depth, reach in ((_share(scan, 0.5), True), (_share(_surface(scan), 0.25), False)):
        sparse = torch.from_numpy(depth)[None, None]
        dense = torch.full_like(sparse, 7.0)
        bracketed = row_bracket(sparse, dense)
        out = row_fills(sparse, dense)
        assert torch.equal(out[bracketed != dense], bracketed[bracketed != dense])  # the brackets first
        assert (not torch.equal(out, bracketed)) is reach


def test_row_fills_on_a_thinned_scan_are_nearer_the_held_out_returns(scan_and_truth):
    """Where the reach replaces a smooth answer (each row's mean, a stand-in for DG's), its error is smaller."""
    scan, _ = scan_and_truth
    half = _share(scan, 0.5)
    held = np.where(half > 0, 0, scan)
    sparse = torch.from_numpy(half)[None, None]
    rows = half.sum(axis=1, keepdims=True) / np.maximum((half > 0).sum(axis=1, keepdims=True), 1)
    dense = torch.from_numpy(np.broadcast_to(rows, half.shape).astype(np.float32).copy())[None, None]
    out = row_fills(sparse, dense)[0, 0].numpy()
    reached = (out != row_bracket(sparse, dense)[0, 0].numpy()) & (held > 0)
    assert reached.sum() > 100
    assert np.abs(out - held)[reached].mean() < 0.5 * np.abs(dense[0, 0].numpy() - held)[reached].mean()


def test_only_depth_denser_than_rings_gets_the_median_fill(scan_and_truth):
    from depthcli.fills import classical_fills, denser_than_rings, median_fill

    scan, _ = scan_and_truth
    dense_share = _share(_surface(scan), 0.25)
    maps = torch.from_numpy(np.stack([scan, _share(scan, 0.5), dense_share, np.zeros_like(scan)]))[:, None]
    assert denser_than_rings(maps).tolist() == [False, False, True, False]
    answer = torch.full_like(maps, 7.0)
    out = classical_fills(maps, answer)
    assert torch.equal(out[1:2], row_fills(maps[1:2], answer[1:2]))
    assert torch.equal(out[2:3], median_fill(maps[2:3], row_fills(maps[2:3], answer[2:3])))
    assert not torch.equal(out[2:3], row_fills(maps[2:3], answer[2:3]))


def _drifting_rings(height: int = 352, width: int = 1216) -> np.ndarray:
    """A coarse LiDAR's rings as a real scan lays them: 8 rows apart, a return every 2 px along each, on
    alternate rows (a ring drifts across image rows), and a few returns (~0.5 %) directly above another."""
    rings = np.zeros((height, width), np.float32)
    for top in range(4, height - 2, 8):
        columns = np.arange(0, width, 2)
        rings[top + columns // 2 % 2, columns] = 20.0
    rows, columns = np.nonzero(rings)
    pick = np.random.default_rng(0).choice(len(rows), len(rows) // 400, replace=False)
    rings[rows[pick] + 2, columns[pick]] = 21.0
    rings[rows[pick] + 1, columns[pick]] = 21.0
    return rings


def test_rings_that_drift_across_rows_are_not_denser_depth(scan_and_truth):
    """A real scan thinned to a VLP's rings has almost no return beside another in its row, and fewer still
    above or below one: not depth denser than a scan (whose 5 % share has 2.6-6.1 % of them above or below)."""
    from depthcli.fills import _neighbour_shares, denser_than_rings

    scan, _ = scan_and_truth
    maps = torch.from_numpy(np.stack([_drifting_rings(*scan.shape), _share(_surface(scan), 0.05)]))[:, None]
    row_share, column_share, _ = _neighbour_shares(maps, 2)
    assert float(row_share[0]) < 8 * float(column_share[0]) and 0 < float(column_share[0]) < 0.01
    assert denser_than_rings(maps, column_neighbours=0.0).tolist() == [True, True]  # the ratio alone
    assert denser_than_rings(maps).tolist() == [False, True]


@pytest.mark.parametrize("kind, lidar", [("coarse", "vlp-16"), ("fine", "os1-128")])
def test_the_whole_scan_choices_run_on_their_lidars_whole_scans_only(tmp_path, scan_and_truth, tiny_weights, tiny_model,
                                                                     tiny_config, kind, lidar):
    """DG's coarse-ring choice (ModelConfig.dg_coarse_choice) on whole scans that neither look like a HDL-64E's
    nor lie on fine rings (the VLP-16's), its fine-ring choice (dg_fine_choice) on those of fine rings (the
    OS1-128's): after the column brackets, in completion_fills and in complete alike, and nowhere else."""
    import dataclasses

    from depthcli.fills import chosen_fill, coarse_rings, fine_rings
    from depthcli.models import DepthModel, FillChoice
    from depthcli.weights import save_checkpoint

    scan, truth = scan_and_truth
    generate(tmp_path / "sim", scenes=1, frames=1, seed=5, layout="kitti", workers=1, preview=False, lidar=lidar)
    other = io.read_kitti_depth(next((tmp_path / "sim" / VAL / "velodyne_raw").glob("*.png")))
    maps = torch.from_numpy(np.stack([scan, other, _share(scan, 0.5), _share(other, 0.5), _share(truth, 0.25)]))[:, None]
    detector, absent = (coarse_rings, fine_rings) if kind == "coarse" else (fine_rings, coarse_rings)
    assert detector(maps).tolist() == [False, True, False, False, False]
    assert not absent(maps).any()
    torch.manual_seed(3)
    choice = FillChoice(4)
    torch.nn.init.normal_(choice.weights.weight, std=0.5)
    weights = [w.detach() for w in choice.weight_list()]
    dense = torch.full_like(maps, 7.0)
    with torch.no_grad():
        plain, chosen = completion_fills(maps, dense), completion_fills(maps, dense, **{f"{kind}_choice": weights})
        assert torch.equal(chosen[1], chosen_fill(maps[1:2], plain[1:2], weights)[0])
        wrong = completion_fills(maps, dense, **{f"{'fine' if kind == 'coarse' else 'coarse'}_choice": weights})
    assert not torch.equal(chosen[1], plain[1])
    assert torch.equal(chosen[[0, 2, 3, 4]], plain[[0, 2, 3, 4]]) and torch.equal(wrong, plain)
    # complete with weights that hold such a choice: the same on that LiDAR's scan, nothing else changes
    config = dataclasses.replace(tiny_config, **{f"dg_{kind}_choice": 4})
    model = DepthModel(config)
    model.load_state_dict({**tiny_model.state_dict(), **{f"dg.{kind}_choice.{k}": v for k, v in choice.state_dict().items()}})
    save_checkpoint(tmp_path / "choice.pt", config, model.state_dict())
    kwargs = dict(device="cpu", precision="fp32")
    with_choice = complete([other, scan], weights=str(tmp_path / "choice.pt"), **kwargs)
    without = complete([other, scan], weights=str(tiny_weights), **kwargs)
    answer = complete(other, weights=str(tiny_weights), keep_input=False, **kwargs)  # what the choice is given
    expected = chosen_fill(torch.from_numpy(other)[None, None], torch.from_numpy(answer)[None, None], weights)[0, 0]
    expected = expected.numpy()
    np.testing.assert_allclose(with_choice[0], np.where(other > 0, other, expected), rtol=1e-5, atol=1e-5)
    assert not np.allclose(with_choice[0], without[0])
    np.testing.assert_array_equal(with_choice[1], without[1])
