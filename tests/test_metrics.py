"""Every metric against hand-computed values; crops; zero filling; baselines; the eval CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import metrics
from depthcli.cli import main
from depthcli.errors import DataError
from depthcli.baselines import ipbasic_fill, linear_fill, nearest_fill, rowcol_fill
from depthcli.evaluate import pair_folders, score_estimation_folders, score_folders
from depthcli.io import write_kitti_depth
from tests.helpers import make_eigen, make_val_selection


def test_estimation_metrics_hand_computed():
    gt = np.array([[2.0, 4.0], [10.0, 0.0]])  # the 0 is invalid
    pred = np.array([[1.0, 5.0], [10.0, 3.0]])
    m = metrics.estimation_metrics(gt, pred)
    # pixels (gt, p): (2, 1), (4, 5), (10, 10)
    assert m["abs_rel"] == pytest.approx((1 / 2 + 1 / 4 + 0) / 3)
    assert m["sq_rel"] == pytest.approx((1 / 2 + 1 / 4 + 0) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 1 + 0) / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(4 / 5) ** 2) / 3))
    # max ratios 2, 1.25, 1: 1.25 is not < 1.25
    assert (m["delta1"], m["delta2"], m["delta3"]) == pytest.approx((1 / 3, 2 / 3, 2 / 3))


def test_estimation_caps_clamp_and_median_scaling():
    gt = np.array([[85.0, 10.0, 20.0]])  # 85 m is beyond the 80 m cap: not scored
    pred = np.array([[1.0, 200.0, 20.0]])  # 200 is clamped to 80
    m = metrics.estimation_metrics(gt, pred)
    assert m["rmse"] == pytest.approx(math.sqrt((70**2 + 0) / 2))
    scaled = metrics.estimation_metrics(np.array([[10.0, 20.0, 30.0]]), np.array([[1.0, 2.0, 3.0]]), median_scaling=True)
    assert scaled["abs_rel"] == pytest.approx(0.0) and scaled["delta1"] == 1.0
    assert metrics.estimation_metrics(np.zeros((2, 2)), np.ones((2, 2))) is None


def test_completion_metrics_hand_computed():
    gt = np.array([[2.0, 4.0, 0.0]])
    pred = np.array([[1.0, 5.0, 9.0]])
    m = metrics.completion_metrics(gt, pred)
    assert m["mae_mm"] == pytest.approx(1000.0)
    assert m["rmse_mm"] == pytest.approx(1000.0)
    inv = np.array([1 / 2 - 1, 1 / 4 - 1 / 5])
    assert m["imae_per_km"] == pytest.approx(np.mean(np.abs(inv)) * 1000)
    assert m["irmse_per_km"] == pytest.approx(np.sqrt(np.mean(inv**2)) * 1000)
    d = np.array([math.log(2), math.log(4 / 5)])
    assert m["log_mae"] == pytest.approx(np.mean(np.abs(d)))
    assert m["log_rmse"] == pytest.approx(np.sqrt(np.mean(d**2)))
    # leaderboard units: SILog x 100, abs rel and sq rel in percent
    assert m["silog_x100"] == pytest.approx(100 * np.sqrt(np.mean(d**2) - np.mean(d) ** 2))
    assert m["abs_rel_pct"] == pytest.approx(100 * (1 / 2 + 1 / 4) / 2)
    assert m["sq_rel_pct"] == pytest.approx(100 * (1 / 4 + 1 / 16) / 2)  # devkit: e^2 / gt^2


def test_devkit_background_interpolation_of_a_row_gap_takes_the_smaller_neighbour():
    pred = np.array([[3.0, 0.0, 0.0, 0.0, 7.0]])
    np.testing.assert_array_equal(metrics.interpolate_background(pred), [[3.0, 3.0, 3.0, 3.0, 7.0]])
    # a nearest fill would give [3, 3, 3, 7, 7]: the devkit scores the 4th pixel as 3 m
    m = metrics.completion_metrics(np.array([[3.0, 3.0, 3.0, 7.0, 7.0]]), pred)
    assert m["mae_mm"] == pytest.approx(4000.0 / 5)


def test_devkit_background_interpolation_of_a_holed_prediction():
    pred = np.array([[0.0, 0.0, 0.0, 0.0, 0.0],
                     [0.0, 2.0, 0.0, 4.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, 0.0],
                     [5.0, 0.0, 0.0, 0.0, 1.0],
                     [0.0, 0.0, 0.0, 0.0, 0.0]])
    filled = metrics.interpolate_background(pred)
    row1 = [2.0, 2.0, 2.0, 4.0, 4.0]  # left end copied, gap -> min(2, 4), right end copied
    row3 = [5.0, 1.0, 1.0, 1.0, 1.0]  # gap -> min(5, 1)
    np.testing.assert_array_equal(filled[1], row1)
    np.testing.assert_array_equal(filled[3], row3)
    np.testing.assert_array_equal(filled[0], row1)  # above the first filled row: copied per column
    np.testing.assert_array_equal(filled[4], row3)  # below the last: copied
    np.testing.assert_array_equal(filled[2], row1)  # between filled rows (devkit: -1): the row above
    np.testing.assert_array_equal(metrics.interpolate_background(np.zeros((2, 2))), np.zeros((2, 2)))
    nan_hole = np.array([[1.0, np.nan, 3.0]])
    np.testing.assert_array_equal(metrics.interpolate_background(nan_hole), [[1.0, 1.0, 3.0]])


def test_devkit_background_interpolation_matches_a_loop_port_on_random_holes():
    rng = np.random.default_rng(3)
    pred = rng.uniform(1, 50, (30, 40))
    pred[rng.random(pred.shape) < 0.7] = 0.0
    pred[5] = 0.0
    pred[:2] = 0.0
    expected = _devkit_loop(pred)
    np.testing.assert_array_equal(metrics.interpolate_background(pred), expected)


def _devkit_loop(depth: np.ndarray) -> np.ndarray:
    """The devkit's interpolateBackground as its loops read, with our rule for inner empty rows."""
    d = np.where(depth > 0, depth, -1.0)
    height, width = d.shape
    for v in range(height):
        count = 0
        for u in range(width):
            if d[v, u] >= 0:
                if count >= 1:
                    u1, u2 = u - count, u - 1
                    if u1 > 0 and u2 < width - 1:
                        d[v, u1:u2 + 1] = min(d[v, u1 - 1], d[v, u2 + 1])
                count = 0
            else:
                count += 1
        valid = np.flatnonzero(d[v] >= 0)
        if len(valid):
            d[v, :valid[0]] = d[v, valid[0]]
            d[v, valid[-1] + 1:] = d[v, valid[-1]]
    for u in range(width):
        valid = np.flatnonzero(d[:, u] >= 0)
        if len(valid):
            d[:valid[0], u] = d[valid[0], u]
            d[valid[-1] + 1:, u] = d[valid[-1], u]
    for v in range(1, height):  # the devkit leaves these at -1
        if (d[v] < 0).all():
            d[v] = d[v - 1]
    return d


def test_crops_match_the_published_pixel_ranges():
    garg = metrics.crop_mask((375, 1242), "garg")
    rows, cols = np.nonzero(garg)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)
    eigen = metrics.crop_mask((375, 1242), "eigen")
    rows, cols = np.nonzero(eigen)
    assert (rows.min(), rows.max() + 1) == (124, 342)
    assert metrics.crop_mask((3, 4), "none").all()


def test_baselines_nearest_and_separable_rowcol():
    sparse = np.zeros((5, 5), np.float32)
    sparse[1, 0], sparse[1, 4] = 2.0, 6.0
    sparse[3, 0], sparse[3, 4] = 4.0, 8.0
    rowcol = rowcol_fill(sparse)
    np.testing.assert_allclose(rowcol[1], [2, 3, 4, 5, 6])
    np.testing.assert_allclose(rowcol[2], [3, 4, 5, 6, 7])  # between the two scan rows
    np.testing.assert_allclose(rowcol[0], rowcol[1])  # above the top line: nearest
    nearest = nearest_fill(sparse)
    assert nearest[0, 1] == 2.0 and nearest[4, 3] == 8.0 and (nearest > 0).all()


def test_delaunay_linear_reproduces_a_plane_inside_the_hull_and_nearest_outside():
    pytest.importorskip("scipy")
    sparse = np.zeros((9, 9), np.float32)
    plane = lambda r, c: 10.0 + 0.5 * r + 0.25 * c  # noqa: E731
    for r, c in ((2, 2), (2, 6), (6, 2), (6, 6), (4, 3), (3, 5)):
        sparse[r, c] = plane(r, c)
    linear = linear_fill(sparse)
    rows, cols = np.mgrid[2:7, 2:7]
    np.testing.assert_allclose(linear[2:7, 2:7], plane(rows, cols), rtol=1e-6)  # linear on every triangle
    assert linear[0, 0] == pytest.approx(plane(2, 2))  # outside the hull: the nearest return
    assert linear[8, 8] == pytest.approx(plane(6, 6))
    # a triangle with a known centroid value: the mean of its corners
    tri = np.zeros((7, 7), np.float32)
    tri[0, 0], tri[0, 6], tri[6, 0] = 3.0, 6.0, 9.0
    assert linear_fill(tri)[2, 2] == pytest.approx(3.0 + 3.0 * 2 / 6 + 6.0 * 2 / 6)
    collinear = np.zeros((4, 4), np.float32)
    collinear[1, :] = 5.0
    np.testing.assert_array_equal(linear_fill(collinear), nearest_fill(collinear))


def test_ipbasic_fills_scan_lines_of_a_plane_densely_and_keeps_near_objects():
    rows, cols = np.mgrid[0:64, 0:96]
    dense = (5.0 + 0.2 * rows).astype(np.float32)
    dense[30:50, 40:60] = 4.0  # a near object in front of the background
    sparse = np.where(rows % 4 == 0, dense, 0.0).astype(np.float32)
    sparse[:, ::3] = 0.0
    out = ipbasic_fill(sparse)
    assert out.shape == sparse.shape and out.dtype == np.float32
    assert (out > 0).all()
    assert np.median(np.abs(out - dense)[20:60, 10:86]) < 0.5
    assert abs(out[40, 50] - 4.0) < 0.3  # the dilation of inverted depth prefers the near surface
    assert (ipbasic_fill(np.zeros((8, 8), np.float32)) == 0).all()


def test_score_folders_pairs_by_name_and_refuses_files_without_a_partner(tmp_path):
    (tmp_path / "pred").mkdir()
    (tmp_path / "gt").mkdir()
    tag = "2011_09_26_drive_0002_sync_{}_{:010d}_image_02.png"
    for i, (gt_value, pred_value) in enumerate(((10.0, 11.0), (20.0, 20.0))):
        # devkit names: a prediction named after its velodyne_raw file pairs with the groundtruth_depth file
        write_kitti_depth(tmp_path / "gt" / tag.format("groundtruth_depth", i), np.full((4, 4), gt_value))
        write_kitti_depth(tmp_path / "pred" / tag.format("velodyne_raw", i), np.full((4, 4), pred_value))
    result = score_folders(tmp_path / "pred", tmp_path / "gt")
    assert result.frames == 2 and result.metrics["mae_mm"] == pytest.approx(500.0)
    write_kitti_depth(tmp_path / "gt" / "c.png", np.ones((4, 4)))
    with pytest.raises(DataError, match=r"1 ground-truth files in .* have no prediction \(c.png\)"):
        pair_folders(tmp_path / "pred", tmp_path / "gt")


def test_cli_eval_estimate_baseline_and_complete_baseline(tmp_path):
    split = make_eigen(tmp_path / "raw")
    runner = CliRunner()
    result = runner.invoke(main, ["eval", "estimate", "--baseline", "mean", "--mean-depth", "10",
                                  "--kitti-raw-root", str(tmp_path / "raw"), "--split-file", str(split),
                                  "--crop", "none", "--json", str(tmp_path / "e.json"), "-q"])
    assert result.exit_code == 0, result.output
    assert "Abs Rel" in result.output and "crop: none" in result.output and "median_scaling: False" in result.output
    out = json.loads((tmp_path / "e.json").read_text())
    # gt points 10, 5, 8 against a constant 10 m
    assert out["metrics"]["abs_rel"] == pytest.approx((0 + 5 / 5 + 2 / 8) / 3)
    assert out["frames"] == 1

    make_val_selection(tmp_path / "kitti", count=2)
    result = runner.invoke(main, ["eval", "complete", "--baseline", "linear", "--kitti-root",
                                  str(tmp_path / "kitti"), "-q"])
    assert result.exit_code == 0, result.output
    assert "RMSE [mm]" in result.output and "iRMSE [1/km]" in result.output and "SILog [x100]" in result.output

    base = tmp_path / "kitti" / "depth_selection" / "val_selection_cropped"
    for name in ("nearest", "rowcol", "ipbasic"):
        result = runner.invoke(main, ["eval", "complete", "--baseline", name, "--val-dir", str(base),
                                      "--json", str(tmp_path / f"{name}.json"), "-q"])
        assert result.exit_code == 0, result.output
        assert "interpolateBackground" in result.output
        assert json.loads((tmp_path / f"{name}.json").read_text())["metrics"]["rmse_mm"] > 0

    result = runner.invoke(main, ["eval", "complete", "--pred", str(tmp_path)])
    assert result.exit_code == 2 and "--pred and --gt go together" in result.output


def test_cli_eval_complete_bracket_scores_the_model_as_complete_bracket_runs_it(tmp_path, tiny_weights):
    from depthcli.data import index_val_selection
    from depthcli.evaluate import evaluate_completion
    from depthcli.inference import load_model

    make_val_selection(tmp_path / "kitti", count=2)
    base = tmp_path / "kitti" / "depth_selection" / "val_selection_cropped"
    runner = CliRunner()
    scores = {}
    for flags in ((), ("--bracket",), ("--no-bracket",)):
        out = tmp_path / f"r{'-'.join(flags)}.json"
        result = runner.invoke(main, ["eval", "complete", "--weights", str(tiny_weights), "--val-dir", str(base),
                                      "--device", "cpu", "--json", str(out), "-q", *flags])
        assert result.exit_code == 0, result.output
        scores[flags] = json.loads(out.read_text())["metrics"]["rmse_mm"]
    predictor = load_model(str(tiny_weights), "cpu", "fp32")
    samples, _ = index_val_selection(base, layout="folder")
    for flags, bracket in (((), None), (("--bracket",), True), (("--no-bracket",), False)):
        expected = evaluate_completion(lambda s: predictor.complete(s, bracket=bracket), samples).metrics["rmse_mm"]
        assert scores[flags] == pytest.approx(expected, rel=1e-6)
    assert scores[("--bracket",)] != scores[("--no-bracket",)]
    refused = runner.invoke(main, ["eval", "complete", "--baseline", "nearest", "--val-dir", str(base), "--bracket"])
    assert refused.exit_code == 2 and "--bracket applies to a model" in refused.output


def test_eigen_benchmark_protocol_scores_all_annotated_pixels_without_cap_or_crop():
    gt = np.array([[0.0, 10.0, 90.0]])  # 90 m counts under eigen_benchmark, not under eigen
    pred = np.array([[5.0, 10.0, 100.0]])  # predictions are clamped to 80 m in both
    rules = metrics.ESTIMATION_PROTOCOLS["eigen_benchmark"]
    bench = metrics.estimation_metrics(gt, pred, gt_range_m=rules.gt_range_m)
    assert bench["rmse"] == pytest.approx(math.sqrt((0 + 10**2) / 2))
    eigen = metrics.estimation_metrics(gt, pred)
    assert eigen["rmse"] == 0.0
    assert rules.crop == "none" and rules.gt_source == "annotated"


def test_eval_estimate_scores_folders_of_pngs_per_image(tmp_path):
    for sub in ("pred", "gt"):
        (tmp_path / sub).mkdir()
    gt = np.zeros((375, 1242))
    gt[200:300, 100:1100] = 10.0
    gt[0:100] = 20.0  # above the Garg crop: not scored by default
    write_kitti_depth(tmp_path / "gt" / "a.png", gt)
    write_kitti_depth(tmp_path / "pred" / "a.png", np.full(gt.shape, 12.5))
    write_kitti_depth(tmp_path / "gt" / "b.png", gt)
    write_kitti_depth(tmp_path / "pred" / "b.png", np.full(gt.shape, 10.0))
    result = score_estimation_folders(tmp_path / "pred", tmp_path / "gt")
    assert result.frames == 2
    assert result.metrics["abs_rel"] == pytest.approx((0.25 + 0.0) / 2)
    assert result.metrics["delta1"] == pytest.approx(0.5)  # 1.25 is not < 1.25
    runner = CliRunner()
    out = runner.invoke(main, ["eval", "estimate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
                               "--crop", "none", "--median-scaling", "--json", str(tmp_path / "r.json"), "-q"])
    assert out.exit_code == 0, out.output
    assert "protocol: eigen:" in out.output and "crop: none" in out.output
    # no crop: 100 x 1000 px at 10 m, 100 x 1242 at 20 m; median scaling makes both predictions 20 m
    in_crop, above = 100 * 1000, 100 * 1242
    assert json.loads((tmp_path / "r.json").read_text())["metrics"]["abs_rel"] == pytest.approx(
        in_crop * 1.0 / (in_crop + above))
    out = runner.invoke(main, ["eval", "estimate", "--pred", str(tmp_path / "pred"), "--gt", "annotated"])
    assert out.exit_code == 2 and "--gt-source annotated" in out.output


def test_velodyne_projection_keeps_the_nearest_point_per_pixel_in_any_order():
    from depthcli.eigen import velodyne_to_depth

    rng = np.random.default_rng(0)
    # many points on few pixels: camera = (-y, -z, x), P = [fx 0 cx 0; 0 fx cy 0; 0 0 1 0]
    x = rng.uniform(2, 60, 5000)
    pixel_u = rng.integers(0, 8, 5000).astype(float)
    pixel_v = rng.integers(0, 6, 5000).astype(float)
    fx, cx, cy = 10.0, 0.0, 0.0
    y = -(pixel_u + 1 - cx) * x / fx  # u = round(fx * -y / x + cx) - 1 = pixel_u
    z = -(pixel_v + 1 - cy) * x / fx
    points = np.column_stack([x, y, z, np.ones_like(x)])
    cam = {"R_rect_00": np.eye(3).ravel(), "P_rect_02": np.array([fx, 0, cx, 0, 0, fx, cy, 0, 0, 0, 1, 0.0])}
    velo = {"R": np.array([0, -1, 0, 0, 0, -1, 1, 0, 0.0]), "T": np.zeros(3)}
    expected = np.full((6, 8), np.inf)
    np.minimum.at(expected, (pixel_v.astype(int), pixel_u.astype(int)), x)
    expected[np.isinf(expected)] = 0
    for order in (np.arange(5000), rng.permutation(5000), np.argsort(x), np.argsort(-x)):
        depth = velodyne_to_depth(points[order], cam, velo, 2, (6, 8))
        np.testing.assert_allclose(depth, expected, rtol=1e-6)


def test_the_flat_road_baseline_is_the_camera_geometry():
    from depthcli.evaluate import ground_plane_depth
    from depthcli.sensors import CAMERA_HEIGHT_M, KITTI_CY, KITTI_FY

    depth = ground_plane_depth(375, 8, cap_m=30.0)
    assert depth.shape == (375, 8) and np.all(depth == depth[:, :1])  # the row alone decides
    assert depth[374, 0] == pytest.approx(KITTI_FY * CAMERA_HEIGHT_M / (374 - KITTI_CY), rel=1e-6)  # ~5.9 m
    assert np.all(depth[:173] == 30.0) and depth.max() == 30.0  # horizon and above: the cap
    assert np.all(np.diff(depth[173:, 0]) <= 0)  # nearer towards the bottom
    half = ground_plane_depth(188, 4, cap_m=30.0)  # half the resolution: the same angles
    assert half[187, 0] == pytest.approx(depth[374, 0], rel=0.02)


def test_cli_eval_estimate_ground_baseline_needs_its_cap(tmp_path):
    split = make_eigen(tmp_path / "raw")
    args = ["eval", "estimate", "--baseline", "ground", "--kitti-raw-root", str(tmp_path / "raw"),
            "--split-file", str(split), "--crop", "none", "-q"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "--baseline ground needs --mean-depth" in result.output
    result = CliRunner().invoke(main, [*args, "--mean-depth", "20"])
    assert result.exit_code == 0, result.output
    assert "Flat road, capped at 20 m" in result.output
