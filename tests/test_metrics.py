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
from depthcli.evaluate import linear_fill, nearest_fill, pair_folders, score_folders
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
    assert m["silog"] == pytest.approx(np.sqrt(np.mean(d**2) - np.mean(d) ** 2))
    assert m["abs_rel"] == pytest.approx((1 / 2 + 1 / 4) / 2)
    assert m["sq_rel"] == pytest.approx((1 / 4 + 1 / 16) / 2)  # devkit: e^2 / gt^2


def test_zero_predictions_are_filled_from_neighbours():
    pred = np.array([[3.0, 0.0, 0.0, 7.0]])
    np.testing.assert_array_equal(metrics.fill_zeros_nearest(pred), [[3.0, 3.0, 7.0, 7.0]])
    m = metrics.completion_metrics(np.array([[3.0, 3.0, 7.0, 7.0]]), pred)
    assert m["mae_mm"] == 0.0


def test_crops_match_the_published_pixel_ranges():
    garg = metrics.crop_mask((375, 1242), "garg")
    rows, cols = np.nonzero(garg)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)
    eigen = metrics.crop_mask((375, 1242), "eigen")
    rows, cols = np.nonzero(eigen)
    assert (rows.min(), rows.max() + 1) == (124, 342)
    assert metrics.crop_mask((3, 4), "none").all()


def test_baselines_nearest_and_separable_linear():
    sparse = np.zeros((5, 5), np.float32)
    sparse[1, 0], sparse[1, 4] = 2.0, 6.0
    sparse[3, 0], sparse[3, 4] = 4.0, 8.0
    linear = linear_fill(sparse)
    np.testing.assert_allclose(linear[1], [2, 3, 4, 5, 6])
    np.testing.assert_allclose(linear[2], [3, 4, 5, 6, 7])  # between the two scan rows
    np.testing.assert_allclose(linear[0], linear[1])  # above the top line: nearest
    nearest = nearest_fill(sparse)
    assert nearest[0, 1] == 2.0 and nearest[4, 3] == 8.0 and (nearest > 0).all()


def test_score_folders_pairs_by_sorted_name_and_refuses_count_mismatch(tmp_path):
    (tmp_path / "pred").mkdir()
    (tmp_path / "gt").mkdir()
    for i, (gt_value, pred_value) in enumerate(((10.0, 11.0), (20.0, 20.0))):
        write_kitti_depth(tmp_path / "gt" / f"b_{i}.png", np.full((4, 4), gt_value))
        write_kitti_depth(tmp_path / "pred" / f"a_{i}.png", np.full((4, 4), pred_value))
    result = score_folders(tmp_path / "pred", tmp_path / "gt")
    assert result.frames == 2 and result.metrics["mae_mm"] == pytest.approx(500.0)
    write_kitti_depth(tmp_path / "gt" / "c.png", np.ones((4, 4)))
    with pytest.raises(DataError, match="counts must match"):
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
    assert "RMSE [mm]" in result.output and "iRMSE [1/km]" in result.output

    result = runner.invoke(main, ["eval", "complete", "--pred", str(tmp_path)])
    assert result.exit_code == 2 and "--pred and --gt go together" in result.output
