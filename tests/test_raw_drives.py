"""Training straight from KITTI raw drives: velodyne scans projected on the fly as sparse input and target.

The raw trees are written in KITTI's published layout by tests/helpers.py (``make_raw_drive``, KITTI's camera):
``<date>/<date>_drive_<id>_sync/{image_02/data/*.png, velodyne_points/data/*.bin}`` and the date's
``calib_cam_to_cam.txt`` / ``calib_velo_to_cam.txt``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import data, eigen
from depthcli.cli import main
from depthcli.errors import DataError
from depthcli.train import data as train_data
from depthcli.sensors import KITTI_HEIGHT, KITTI_WIDTH
from tests.helpers import DATE, drive_name, make_raw_drive, make_vkitti2


def test_raw_drives_are_indexed_with_their_scan_image_and_calibration(tmp_path):
    raw = tmp_path / "raw"
    make_raw_drive(raw, frames=((1, 5), (1, 6), (2, 7)))
    (raw / DATE / drive_name(1) / "image_02" / "data" / "0000000006.png").unlink()  # a scan without its image
    samples, report = data.index_kitti_raw(raw)
    assert [(s.sequence, s.rgb.name) for s in samples] == [
        (f"{drive_name(1)}/image_02", "0000000005.png"), (f"{drive_name(2)}/image_02", "0000000007.png")]
    assert all(s.kind == "kitti_raw" and s.dense == s.sparse and s.dense.suffix == ".bin" for s in samples)
    assert report.usable == 2 and report.missing == {"without its camera image": 1}

    other = tmp_path / "other" / "2011_01_01" / "2011_01_01_drive_0001_sync" / "velodyne_points" / "data"
    other.mkdir(parents=True)
    (other / "0000000000.bin").write_bytes(np.zeros((1, 4), np.float32).tobytes())
    assert data.index_kitti_raw(tmp_path / "other")[1].missing == {"without the date's calibration": 1}
    with pytest.raises(DataError, match="no velodyne scans found"):
        data.index_kitti_raw(tmp_path / "raw" / DATE / drive_name(1) / "image_02")


def test_a_raw_frame_reads_as_its_projected_scan_for_input_and_target(tmp_path):
    raw = tmp_path / "raw"
    make_raw_drive(raw, frames=((1, 5),))
    split = tmp_path / "split.txt"
    split.write_text(f"{DATE}/{drive_name(1)} 0000000005 l\n")
    sample = data.index_kitti_raw(raw)[0][0]
    frame = data.read_frame(sample, max_depth_m=80.0)
    items, _ = eigen.index_eigen(eigen.read_eigen_list(split), raw)
    expected = eigen.read_eigen_gt(items[0], raw)  # the Eigen ground truth of the same frame
    np.testing.assert_array_equal(frame.dense_m, expected)
    np.testing.assert_array_equal(frame.sparse_m, expected)
    np.testing.assert_array_equal(frame.dense_valid, expected > 0)
    assert frame.rgb.shape == (KITTI_HEIGHT, KITTI_WIDTH, 3) and frame.sky is None and (expected > 0).sum() > 1000
    assert sample.camera == pytest.approx((721.5377, 172.854))  # KITTI's camera: read as it is
    np.testing.assert_array_equal(data.read_lidar_mask(sample), expected > 0)
    capped = data.read_frame(sample, max_depth_m=6.0)
    assert capped.dense_m.max() == 6.0  # the wall is 20 m ahead


def test_a_garbled_calibration_or_damaged_scan_is_one_line_naming_the_file(tmp_path):
    raw = tmp_path / "raw"
    make_raw_drive(raw, frames=((1, 5),))
    sample = data.index_kitti_raw(raw)[0][0]
    calib = raw / DATE / "calib_cam_to_cam.txt"
    good = calib.read_text()
    calib.write_text(good.replace("P_rect_02: ", "P_rect_02: 1 2 "))  # 14 numbers, not 12
    with pytest.raises(DataError, match=r"calib_cam_to_cam.txt: needs 'P_rect_02: ' with 12 numbers, found 14"):
        data.read_frame(sample, 80.0)
    calib.write_text(good)
    points = np.fromfile(sample.dense, np.float32).reshape(-1, 4)
    points[0, 0] = np.nan
    points.tofile(sample.dense)
    with pytest.raises(DataError, match=r"0000000005.bin: 1 of 8000 points are not finite"):
        data.read_frame(sample, 80.0)


def test_draw_training_sample_mixes_raw_frames_and_masks_synthetic_depth_with_their_scans(tmp_path):
    make_raw_drive(tmp_path / "raw", frames=((1, 5), (1, 6)))
    make_vkitti2(tmp_path / "vk", frames=2)
    real, _ = data.index_kitti_raw(tmp_path / "raw")
    synthetic, _ = data.index_vkitti(tmp_path / "vk")
    sources = train_data.TrainSources(tuple(real), tuple(synthetic), tuple(real))
    kinds = set()
    for index in range(10):
        sample = train_data.draw_training_sample(sources, index, 0, (32, 64), 0.5, 80.0, flip=False)
        kinds.add(bool(sample["synthetic"]))
        on = sample["sparse_m"] > 0
        if sample["synthetic"]:  # eq. 2: the dense synthetic depth kept where a real scan has a return
            assert np.array_equal(sample["sparse_m"][on], sample["dense_m"][on])
        else:
            assert np.array_equal(sample["sparse_m"], sample["dense_m"])
    assert kinds == {True, False}


def test_cli_trains_on_raw_drives_and_virtual_kitti(tmp_path):
    raw = tmp_path / "raw"
    make_raw_drive(raw, frames=((1, 5), (1, 6), (1, 7)))
    make_vkitti2(tmp_path / "vk", frames=3)
    out = tmp_path / "run"
    result = CliRunner().invoke(main, [
        "train", "--out", str(out), "--data", "kitti,vkitti", "--kitti-raw-root", str(raw),
        "--vkitti-root", str(tmp_path / "vk"), "--config-preset", "tiny", "--crop", "32x64",
        "--steps", "2", "-b", "2", "--workers", "0", "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    assert "kitti raw" in result.output and (out / "final.pt").is_file()
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert any("loss" in r or "losses" in r or "step" in r for r in records)

    broken = tmp_path / "broken"
    make_raw_drive(broken, frames=((1, 5), (1, 6)))
    (broken / DATE / "calib_velo_to_cam.txt").write_text("calib_time: x\nR: 0 -1 0\n")
    result = CliRunner().invoke(main, [
        "train", "--out", str(tmp_path / "run2"), "--data", "kitti", "--kitti-raw-root", str(broken),
        "--config-preset", "tiny", "--crop", "32x64", "--steps", "1", "-b", "1", "--workers", "0",
        "--device", "cpu", "-q"])
    assert result.exit_code != 0 and "Traceback" not in result.output
    assert "calib_velo_to_cam.txt: needs 'R: ' with 9 numbers, found 3" in result.output


def test_a_real_scans_mask_is_read_once_and_cannot_be_changed(tmp_path, monkeypatch):
    make_raw_drive(tmp_path / "raw", frames=((1, 5),))
    sample = data.index_kitti_raw(tmp_path / "raw")[0][0]
    reads = []
    real = data.read_scan_depth
    monkeypatch.setattr(data, "read_scan_depth", lambda *args, **kwargs: reads.append(args) or real(*args, **kwargs))
    first, again = data.read_lidar_mask(sample), data.read_lidar_mask(sample)
    assert first is again and len(reads) == 1 and first.any()
    with pytest.raises(ValueError):
        first[0, 0] = True
