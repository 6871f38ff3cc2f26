"""``depthmt synth --camera-height``: the camera (and the LiDAR with it) mounted higher or lower."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import io
from depthcli.cli import main
from depthcli.synth import generate, rig

SIZE = (310, 94)  # 1/4 of KITTI's 1242 x 375
DRIVE = "kitti_raw/2000_01_01/2000_01_01_drive_0001_sync"


def _tree(root: Path, camera_height_m: float) -> Path:
    out = root / f"h{camera_height_m:g}"
    generate(out, scenes=1, frames=1, seed=11, layout="both", size=SIZE, workers=1, preview=False,
             variations=("clone",), camera_height_m=camera_height_m)
    return out


@pytest.fixture(scope="module")
def trees(tmp_path_factory) -> dict:
    """The same scene seen from a camera at KITTI's height and from one 2.2 m high."""
    root = tmp_path_factory.mktemp("heights")
    return {h: _tree(root, h) for h in (1.65, 2.2)}


def test_the_camera_sits_at_its_height_and_the_lidar_keeps_kittis_place_above_it():
    for height in (1.2, 1.65, 2.2):
        camera = rig.Camera(*SIZE, lidar_height_m=height + 0.08, camera_height_m=height)
        a, b = camera.velo_to_cam
        # the camera centre in the LiDAR's frame (z up): KITTI's is 0.08 m below it, at any height
        assert np.linalg.solve(a, -b)[2] == pytest.approx(-0.08, abs=0.01)
    np.testing.assert_allclose(rig.Camera(*SIZE).velo_to_cam_t_m, rig.VELO_TO_CAM_T)  # the default: KITTI's
    # the LiDAR held at 1.73 m while the camera goes to 2.2 m: the camera is 0.47 m above it
    low_lidar = rig.Camera(*SIZE, lidar_height_m=1.73, camera_height_m=2.2)
    a, b = low_lidar.velo_to_cam
    assert np.linalg.solve(a, -b)[2] == pytest.approx(0.47, abs=0.01)


def test_a_higher_camera_sees_the_road_farther_away_and_its_lidar_rides_higher(trees):
    low, high = (json.loads((trees[h] / "stats.json").read_text()) for h in (1.65, 2.2))
    assert (low["camera_height_m"], low["lidar_height_m"]) == (1.65, 1.73)
    assert (high["camera_height_m"], high["lidar_height_m"]) == (2.2, pytest.approx(2.28))
    # the camera: the road in the bottom rows lies fy * h / (row - cy) away, so its depth scales with h
    depth = {h: io.read_vkitti_depth(next((trees[h] / "vkitti").rglob("depth_00000.png"))) for h in trees}
    bottom = slice(SIZE[1] - 6, SIZE[1]), slice(SIZE[0] // 3, 2 * SIZE[0] // 3)
    ratio = np.median(depth[2.2][bottom] / depth[1.65][bottom])
    assert ratio == pytest.approx(2.2 / 1.65, rel=0.05)
    camera = rig.Camera(*SIZE, camera_height_m=2.2)
    rows = np.arange(bottom[0].start, bottom[0].stop) - camera.K[1, 2]
    flat = camera.K[1, 1] * 2.2 / rows
    assert np.median(depth[2.2][bottom], axis=1) == pytest.approx(flat, rel=0.1)
    # the LiDAR: the lane just ahead lies its height (camera + 0.08 m) below it
    for h in trees:
        scan = np.fromfile(trees[h] / DRIVE / "velodyne_points/data/0000000000.bin", dtype=np.float32).reshape(-1, 4)
        ahead = (scan[:, 0] > 4) & (scan[:, 0] < 10) & (np.abs(scan[:, 1]) < 1.5)
        assert np.median(scan[ahead, 2]) == pytest.approx(-(h + 0.08), abs=0.1)


def test_cli_camera_height(tmp_path):
    out = tmp_path / "s"
    result = CliRunner().invoke(main, ["synth", str(out), "--layout", "kitti", "--scenes", "1", "--frames", "1",
                                       "--size", "124x38", "--camera-height", "1.9", "--no-preview"])
    assert result.exit_code == 0, result.output
    assert "camera 1.9 m above the road" in result.output
    assert json.loads((out / "stats.json").read_text())["camera_height_m"] == 1.9
    for bad in ("0", "-1", "nan", "9"):
        refused = tmp_path / f"r{bad}"
        result = CliRunner().invoke(main, ["synth", str(refused), "--size", "64x32", "--camera-height", bad])
        assert result.exit_code == 2 and f"--camera-height {float(bad)!r}: expected the camera's height above the road" \
            in result.output
        assert len(result.output.strip().splitlines()) == 1 and not refused.exists()
