"""Other cameras: ``depthmt synth --fx`` renders one, ``depthmt eval estimate --calib-fx`` scores with its focal length."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import io
from depthcli.cli import main
from depthcli.data import index_kitti_raw
from depthcli.eigen import index_eigen, read_eigen_list
from depthcli.evaluate import evaluate_estimation
from depthcli.projection import read_calib_fx, read_scan_depth
from depthcli.synth import generate, rig

SIZE = (200, 120)  # not KITTI's aspect ratio
FX = 150.0
DRIVE = "2000_01_01_drive_0001_sync"


@pytest.fixture(scope="module")
def other_camera(tmp_path_factory):
    out = tmp_path_factory.mktemp("cam")
    generate(out, scenes=1, frames=2, seed=3, layout="both", size=SIZE, workers=1, variations=("clone",),
             preview=False, fx=FX)
    return out


def test_the_camera_has_square_pixels_and_kittis_relative_principal_point():
    kitti = rig.Camera(1242, 375).K
    other = rig.Camera(*SIZE, fx=FX).K
    assert other[0, 0] == other[1, 1] == FX
    np.testing.assert_allclose(other[:2, 2] / np.array(SIZE), kitti[:2, 2] / np.array([1242, 375]))
    scaled = rig.Camera(*SIZE).K  # without fx: KITTI's intrinsics scaled per axis, as before
    assert scaled[0, 0] == pytest.approx(kitti[0, 0] * SIZE[0] / 1242)


def test_calibration_intrinsics_and_scans_agree_with_the_camera(other_camera):
    date = other_camera / "kitti_raw" / "2000_01_01"
    assert read_calib_fx(date, 2) == pytest.approx(FX, abs=1e-3)
    intrinsic = (other_camera / "vkitti" / "Scene01" / "clone" / "intrinsic.txt").read_text().splitlines()
    assert float(intrinsic[1].split()[2]) == pytest.approx(FX)
    sample = index_kitti_raw(other_camera / "kitti_raw")[0][0]
    projected = read_scan_depth(sample.dense, date, 2, sample.rgb)
    written = io.read_kitti_depth(other_camera / "kitti" / "data_depth_velodyne" / "val" / DRIVE / "proj_depth"
                                  / "velodyne_raw" / "image_02" / sample.rgb.name)
    assert projected.shape == written.shape == (SIZE[1], SIZE[0])
    # the Eigen projection puts a point at round(u) - 1 (monodepth parity), velodyne_raw at round(u)
    projected, written = projected[:-1, :-1], written[1:, 1:]
    both = (projected > 0) & (written > 0)
    assert both.sum() > 100 and np.mean((projected > 0) == (written > 0)) > 0.99
    # Eigen depth is the velodyne x, velodyne_raw the camera z: KITTI's camera sits ~0.27 m ahead of the LiDAR
    offset = projected[both] - written[both]
    assert 0.2 < np.median(offset) < 0.35 and np.percentile(np.abs(offset - np.median(offset)), 90) < 0.05


def test_eval_gives_the_model_each_frames_calibrated_focal_length(other_camera, tmp_path):
    split = tmp_path / "split.txt"
    split.write_text(f"2000_01_01/{DRIVE} 0000000000 l\n2000_01_01/{DRIVE} 0000000001 l\n")
    items, _ = index_eigen(read_eigen_list(split), other_camera / "kitti_raw")
    seen = []

    def estimate(rgbs, fx=None):
        seen.append(fx)
        return [np.full(rgb.shape[:2], 10.0, np.float32) for rgb in rgbs]

    evaluate_estimation(estimate, items, other_camera / "kitti_raw", calib_fx=True)
    assert len(seen) == 2 and all(f == [pytest.approx(FX, abs=1e-3)] for f in seen)
    evaluate_estimation(estimate, items, other_camera / "kitti_raw")
    assert seen[2:] == [None, None]
    result = CliRunner().invoke(main, ["eval", "estimate", "--baseline", "ground", "--mean-depth", "17", "--calib-fx",
                                       "--split-file", str(split), "--kitti-raw-root", str(other_camera / "kitti_raw")])
    assert result.exit_code == 2 and "--calib-fx is for models" in result.output


def test_synth_refuses_a_focal_length_that_is_not_one(tmp_path):
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "s"), "--size", "64x32", "--fx", "-3"])
    assert result.exit_code == 2 and "--fx must be a focal length" in result.output
    assert not (tmp_path / "s").exists()
