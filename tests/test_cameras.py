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
from depthcli.projection import read_calib_camera, read_scan_depth
from depthcli.sensors import KITTI_FX as KITTI_FX_PX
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
    fx, cy = read_calib_camera(date, 2)
    assert fx == pytest.approx(FX, abs=1e-3) and cy == pytest.approx(rig.Camera(*SIZE, fx=FX).K[1, 2], abs=1e-3)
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

    def estimate(rgbs, fx=None, cy=None):
        seen.append((fx, cy))
        return [np.full(rgb.shape[:2], 10.0, np.float32) for rgb in rgbs]

    evaluate_estimation(estimate, items, other_camera / "kitti_raw", calib_fx=True)
    row = rig.Camera(*SIZE, fx=FX).K[1, 2]
    assert len(seen) == 2 and all(f == ([pytest.approx(FX, abs=1e-3)], [pytest.approx(row, abs=1e-3)]) for f in seen)
    evaluate_estimation(estimate, items, other_camera / "kitti_raw")
    assert seen[2:] == [(None, None), (None, None)]
    result = CliRunner().invoke(main, ["eval", "estimate", "--baseline", "ground", "--mean-depth", "17", "--calib-fx",
                                       "--split-file", str(split), "--kitti-raw-root", str(other_camera / "kitti_raw")])
    assert result.exit_code == 2 and "--calib-fx is for models" in result.output


def test_synth_refuses_a_focal_length_that_is_not_one(tmp_path):
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "s"), "--size", "64x32", "--fx", "-3"])
    assert result.exit_code == 2 and "--fx must be a focal length" in result.output
    assert not (tmp_path / "s").exists()


# ----------------------------------------------------------------------------- KITTI framing


def _rows(height: int, width: int = 3) -> np.ndarray:
    """An image whose every pixel holds its row number (float), to see which rows a crop takes."""
    return np.repeat(np.arange(height, dtype=np.float32)[:, None], width, axis=1)


@pytest.mark.parametrize("height, cy, crops_expected", [
    (587, 293.0, 2),     # a tall image: the window around the horizon, then the rows below it
    (300, 100.0, 1),     # horizon high in the image: the window starts above it and covers the rest
    (375, 172.854, 0),   # KITTI's own framing: nothing to do
])
def test_framing_puts_the_principal_point_on_kittis_row(height, cy, crops_expected):
    from depthcli.framing import Framing
    from depthcli.sensors import KITTI_CY, KITTI_HEIGHT

    framing = Framing.of(height, cy)
    assert framing.needed == (crops_expected > 0)
    if not framing.needed:
        return
    assert framing.top == round(cy - KITTI_CY) and framing.bottom - framing.top == KITTI_HEIGHT
    first = max(framing.top, 0)
    crops = framing.crops(_rows(height))
    assert len(crops) == crops_expected and crops[0].shape[0] == KITTI_HEIGHT
    if len(crops) > 1:
        assert crops[1].shape[0] == height - first
    # the window's row KITTI_CY is the principal point's row; rows outside the image repeat the edge rows
    window = crops[0][:, 0]
    assert window[int(round(KITTI_CY))] == round(cy)
    np.testing.assert_array_equal(window, np.clip(np.arange(framing.top, framing.bottom), 0, height - 1))
    depth = framing.compose(crops)  # "depth" = the row each pixel came from
    np.testing.assert_array_equal(depth[first:, 0], np.arange(first, height))  # every row from its own crop
    assert (depth[:first] == depth[first]).all()  # above the window: its top row


def test_estimate_with_kittis_camera_given_is_what_it_is_without(tiny_weights):
    from depthcli.inference import load_model
    from depthcli.sensors import KITTI_CY, KITTI_FX

    predictor = load_model(str(tiny_weights), "cpu", "fp32")
    rgb = np.random.default_rng(0).integers(0, 256, (375, 200, 3), dtype=np.uint8)
    plain = predictor.estimate([rgb])[0]
    np.testing.assert_array_equal(predictor.estimate([rgb], fx=KITTI_FX, cy=KITTI_CY)[0], plain)
    # another camera: the image is framed, so the output differs but keeps the input's size
    tall = np.random.default_rng(1).integers(0, 256, (500, 200, 3), dtype=np.uint8)
    out = predictor.estimate([tall, rgb], fx=[KITTI_FX, None], cy=[300.0, None])
    assert out[0].shape == (500, 200) and np.array_equal(out[1], plain)


def test_training_frames_of_another_camera_are_shown_as_estimate_shows_them(other_camera, tmp_path):
    """Through the focal-length resize and KITTI framing, another camera's frame looks like KITTI's:
    the road at the bottom rows lies at the depths a KITTI-camera frame of the same scene has there."""
    from depthcli.data import index_vkitti, read_frame
    from depthcli.sensors import KITTI_HEIGHT, KITTI_WIDTH

    kitti = tmp_path / "kitti_cam"
    generate(kitti, scenes=1, frames=1, seed=3, layout="vkitti", size=(KITTI_WIDTH, KITTI_HEIGHT), workers=1,
             variations=("clone",), preview=False)
    ours = read_frame(index_vkitti(other_camera / "vkitti")[0][0], 80.0)
    theirs = read_frame(index_vkitti(kitti / "vkitti")[0][0], 80.0)
    assert theirs.rgb.shape == (KITTI_HEIGHT, KITTI_WIDTH, 3)  # KITTI's own camera: unchanged
    assert ours.rgb.shape[0] == KITTI_HEIGHT and ours.dense_m.shape == ours.rgb.shape[:2]
    assert ours.rgb.shape[1] == round(SIZE[0] * KITTI_FX_PX / FX)
    # the bottom rows: road seen from the same height through the same (canonical) camera
    for row in (300, 340, 370):
        a, b = np.median(ours.dense_m[row][ours.dense_valid[row]]), np.median(theirs.dense_m[row])
        assert abs(a / b - 1) < 0.1, (row, a, b)
    assert ours.dense_valid.all()  # this camera's KITTI window lies inside its resized image


def test_a_window_leaving_the_image_is_padded_with_unscored_depth():
    from depthcli.data import Frame, canonical_frame
    from depthcli.sensors import KITTI_FX, KITTI_HEIGHT

    rgb = np.random.default_rng(0).integers(0, 256, (300, 40, 3), dtype=np.uint8)
    dense = np.full((300, 40), 12.0, np.float32)
    frame = Frame(rgb, dense, np.ones((300, 40), bool), dense * (np.arange(40) % 3 == 0), None)
    out = canonical_frame(frame, KITTI_FX, 100.0, "f.png")  # horizon high: the window starts 73 rows above
    assert out.rgb.shape == (KITTI_HEIGHT, 40, 3)
    assert not out.dense_valid[:73].any() and (out.dense_m[:73] == 0).all() and (out.sparse_m[:73] == 0).all()
    np.testing.assert_array_equal(out.rgb[:73], np.broadcast_to(rgb[0], (73, 40, 3)))  # edge rows repeated
    np.testing.assert_array_equal(out.dense_m[73:373], dense)  # rows [-73, 302): 2 padded rows below too
    assert not out.dense_valid[373:].any()


def test_scan_returns_move_to_their_pixel_and_keep_their_depth():
    from depthcli.imgproc import move_returns

    sparse = np.zeros((4, 6), np.float32)
    sparse[0, 0], sparse[1, 1], sparse[3, 5] = 5.0, 7.0, 9.0
    down = move_returns(sparse, (2, 3))  # 2 x 2 pixels become one: the nearest return of each wins
    np.testing.assert_array_equal(down, [[5.0, 0, 0], [0, 0, 9.0]])
    up = move_returns(sparse, (8, 12))
    assert (up > 0).sum() == 3 and sorted(up[up > 0]) == [5.0, 7.0, 9.0]
