"""Dataset loaders on tiny trees in each published layout; eq. 2 masking; Eigen projection.

The tree builders live in tests/helpers.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthcli import data, eigen
from depthcli.train import data as train_data
from depthcli.errors import DataError
from tests.helpers import (DATE, HEIGHT, WIDTH, drive_name, make_eigen, make_kitti, make_val_selection, make_vkitti1,
                           make_vkitti2)

def test_kitti_completion_layout_and_missing_partners(tmp_path):
    make_kitti(tmp_path / "kitti", tmp_path / "raw", frames=(5, 6, 7), missing_rgb=1)
    samples, report = data.index_kitti_completion(tmp_path / "kitti", tmp_path / "raw", "train")
    assert len(samples) == 2 and report.usable == 2
    assert report.missing == {"without KITTI raw RGB": 1}
    assert "0000000007.png" in report.summary()
    frame = data.read_frame(samples[0], 80.0)
    assert frame.rgb.shape == (HEIGHT, WIDTH, 3) and frame.sparse_m.shape == (HEIGHT, WIDTH)
    assert frame.dense_valid.sum() == (frame.dense_m > 0).sum() > 0
    assert not frame.dense_valid[0].any()  # annotated ground truth is empty at the top


def test_missing_roots_are_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("DEPTHMT_KITTI_ROOT", raising=False)
    with pytest.raises(DataError, match="--kitti-root"):
        data.index_kitti_completion(None, tmp_path, "train")
    with pytest.raises(DataError, match="velodyne_raw/image_02"):
        data.index_kitti_completion(tmp_path, tmp_path, "train")
    with pytest.raises(DataError, match="vkitti_1.3.1_rgb"):
        data.index_vkitti(tmp_path)


def test_roots_precedence(tmp_path, monkeypatch):
    config = tmp_path / "roots.json"
    config.write_text('{"kitti_root": "/from/file", "vkitti_root": "/v/file"}')
    monkeypatch.setenv("DEPTHMT_KITTI_ROOT", "/from/env")
    monkeypatch.setenv("DEPTHMT_KITTI_RAW_ROOT", "/raw/env")
    roots = data.resolve_roots(vkitti_root="/v/option", roots_file=config)
    assert roots == data.DataRoots(Path("/from/file"), Path("/raw/env"), Path("/v/option"))


def test_val_selection_cropped(tmp_path):
    make_val_selection(tmp_path, count=2)
    samples, report = data.index_val_selection(tmp_path)
    assert len(samples) == 2 and not report.missing
    assert "_groundtruth_depth_" in samples[0].dense.name and "_velodyne_raw_" in samples[0].sparse.name


@pytest.mark.parametrize("version", ["1.3.1", "2"])
def test_vkitti_layouts_and_sky(tmp_path, version):
    if version == "1.3.1":
        make_vkitti1(tmp_path, frames=2)
        expected, name = 4, "vkitti 1.3.1"
    else:
        make_vkitti2(tmp_path, frames=3, missing_depth=1)
        expected, name = 4, "vkitti 2"
    samples, report = data.index_vkitti(tmp_path)
    assert len(samples) == expected and report.name == name
    if version == "2":
        assert report.missing == {"without depth": 2}
    frame = data.read_frame(samples[0], 80.0)
    assert frame.sky[:4].all() and not frame.sky[4:].any()
    assert np.all(frame.dense_m[:4] == 80.0) and frame.dense_valid.all()  # sky: far and valid
    assert frame.dense_m.max() <= 80.0


def test_eq2_synthetic_sparse_keeps_depth_only_where_the_real_scan_has_returns():
    dense = np.arange(12, dtype=np.float32).reshape(3, 4) + 1
    mask = np.zeros((3, 4), bool)
    mask[1, 1] = mask[2, 3] = mask[0, 0] = True
    sky = np.zeros((3, 4), bool)
    sky[0] = True
    sparse = train_data.synthetic_sparse(dense, mask, sky)
    expected = np.zeros((3, 4), np.float32)
    expected[1, 1], expected[2, 3] = dense[1, 1], dense[2, 3]  # (0, 0) is sky: no LiDAR return
    np.testing.assert_array_equal(sparse, expected)


def _mixed_sources(tmp_path) -> train_data.TrainSources:
    """A small KITTI completion tree (real) and a Virtual KITTI 2 one (synthetic), their scans the masks."""
    make_kitti(tmp_path / "kitti", tmp_path / "raw")
    make_vkitti2(tmp_path / "vk", frames=2)
    real, _ = data.index_kitti_completion(tmp_path / "kitti", tmp_path / "raw", "train")
    synthetic, _ = data.index_vkitti(tmp_path / "vk")
    return train_data.TrainSources(tuple(real), tuple(synthetic), tuple(real))


def test_draw_training_sample_is_deterministic_and_uses_real_masks(tmp_path):
    sources = _mixed_sources(tmp_path)
    seen = set()
    for index in range(12):
        a = train_data.draw_training_sample(sources, index, 0, (32, 64), 0.5, 80.0)
        b = train_data.draw_training_sample(sources, index, 0, (32, 64), 0.5, 80.0)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
        assert a["rgb"].shape == (32, 64, 3) and a["sparse_m"].shape == (32, 64)
        seen.add(bool(a["synthetic"]))
        if a["synthetic"]:
            on = a["sparse_m"] > 0
            np.testing.assert_array_equal(a["sparse_m"][on], a["dense_m"][on])
            assert 0 < on.mean() < 0.5
    assert seen == {True, False}
    with pytest.raises(DataError, match="smaller than"):
        train_data.draw_training_sample(sources, 0, 0, (64, 128), 0.5, 80.0)


def test_simulated_scan_mask_density_and_empty_top():
    mask = train_data.simulated_scan_mask((375, 1242), np.random.default_rng(0))
    assert 0.03 < mask.mean() < 0.07
    assert not mask[:100].any()


def test_the_simulated_scan_has_the_synthetic_lidars_beams():
    from depthcli import sensors
    from depthcli.synth import lidar

    mask = train_data.simulated_scan_mask((375, 1242), np.random.default_rng(0))
    shift_deg = np.random.default_rng(0).uniform(-0.5, 0.5) * (sensors.UPPER_TOP_DEG - sensors.UPPER_BOTTOM_DEG) / 31
    rows = np.rint(sensors.KITTI_CY - sensors.KITTI_FY * np.tan(np.deg2rad(sensors.beam_elevations_deg() + shift_deg)))
    np.testing.assert_array_equal(np.nonzero(mask.any(axis=1))[0], np.unique(rows[(rows >= 0) & (rows < 375)]))
    # the synthetic LiDAR is the same 64 nominal elevations plus small per-laser calibration offsets
    synthetic = np.rad2deg(lidar.make_lidar(np.random.default_rng(1)).elevations_rad)
    assert np.abs(synthetic - sensors.beam_elevations_deg()).max() < 5 * lidar.BEAM_OFFSET_DEG


def test_velodyne_projection_known_pixels(tmp_path):
    split = make_eigen(tmp_path / "raw")
    frames = eigen.read_eigen_list(split)
    assert frames == [eigen.EigenFrame(DATE, drive_name(1), "0000000005", 2)]
    items, report = eigen.index_eigen(frames, tmp_path / "raw")
    depth = eigen.read_eigen_gt(items[0], tmp_path / "raw")
    expected = np.zeros((HEIGHT, WIDTH), np.float32)
    expected[19, 39], expected[14, 29], expected[19, 0] = 10.0, 5.0, 8.0
    np.testing.assert_array_equal(depth, expected)


def test_eigen_list_errors_and_annotated_variant(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26/2011_09_26_drive_0002_sync 69\n")
    with pytest.raises(DataError, match="bad.txt:1"):
        eigen.read_eigen_list(bad)
    split = make_eigen(tmp_path / "raw", frames=((1, 5), (1, 6)))
    make_kitti(tmp_path / "kitti", tmp_path / "raw2", frames=(5,))  # annotated gt only for frame 5
    items, report = eigen.index_eigen(eigen.read_eigen_list(split), tmp_path / "raw", "annotated", tmp_path / "kitti")
    assert [i.frame.frame for i in items] == ["0000000005"]
    assert report.missing == {"without annotated ground truth": 1}


def test_a_crop_a_little_taller_than_the_frame_is_padded_like_inference(tmp_path):
    make_kitti(tmp_path / "kitti", tmp_path / "raw", frames=(5,))
    real, _ = data.index_kitti_completion(tmp_path / "kitti", tmp_path / "raw", "train")
    sources = train_data.TrainSources(tuple(real), (), tuple(real))
    frame = data.read_frame(real[0], 80.0)
    height, width = frame.rgb.shape[:2]  # 48 x 96
    sample = train_data.draw_training_sample(sources, 0, 0, (64, 64), 0.5, 80.0, flip=False, pad_limit=31)
    assert sample["rgb"].shape == (64, 64, 3)
    rows = height  # the whole frame height is in the crop, then 16 padded rows
    np.testing.assert_array_equal(sample["rgb"][rows:], np.repeat(sample["rgb"][rows - 1:rows], 64 - rows, axis=0))
    assert not sample["dense_valid"][rows:].any() and not sample["sparse_m"][rows:].any()
    assert sample["dense_valid"][:rows].any()
    with pytest.raises(DataError, match="smaller than"):
        train_data.draw_training_sample(sources, 0, 0, (96, 64), 0.5, 80.0, pad_limit=31)
