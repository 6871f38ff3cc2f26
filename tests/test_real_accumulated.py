"""benchmarks/real_accumulated.py: scans of a moving LiDAR registered and accumulated, then scored."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthcli.io import read_kitti_depth
from tests.helpers import load_benchmark

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "real_accumulated.py"
pytestmark = pytest.mark.skipif(not SCRIPT.is_file(), reason="benchmarks/ is not part of an installed package")
pytest.importorskip("scipy", reason="the benchmark's registration needs scipy (depthmt[baselines])")
STEP_M = 0.4  # how far the car drives between scans



def _scan(x0: float) -> np.ndarray:
    """A 64-ring scan from (x0, 0, 0) of a static street: a road 1.73 m below, a wall 25 m ahead, a wall
    6 m to the left, a box on the road; points in the scanner's frame (x forward, y left, z up)."""
    azimuth = np.radians(np.arange(-180.0, 180.0, 0.2))
    points = []
    for elevation in np.radians(np.linspace(2.0, -24.8, 64)):
        ray = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                        np.full_like(azimuth, np.sin(elevation))], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            hits = [np.where(ray[:, 2] < 0, -1.73 / ray[:, 2], np.inf),            # road
                    np.where(ray[:, 0] > 0, (25.0 - x0) / ray[:, 0], np.inf),      # front wall
                    np.where(ray[:, 1] > 0, 6.0 / ray[:, 1], np.inf)]              # left wall
            box = np.where(ray[:, 0] > 0, (12.0 - x0) / ray[:, 0], np.inf)         # a box's face, 12 m ahead
            y, z = ray[:, 1] * box, ray[:, 2] * box
            hits.append(np.where((np.abs(y + 2.0) < 1.0) & (z < 0.0), box, np.inf))
        distance = np.min(hits, axis=0)
        seen = np.isfinite(distance) & (distance < 60)
        points.append(np.concatenate([ray[seen] * distance[seen, None], np.ones((seen.sum(), 1))], axis=1))
    return np.concatenate(points).astype(np.float32)


def _drive(root: Path, frames: int) -> Path:
    drive = root / "2011_09_26" / "2011_09_26_drive_0001_sync"
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    for frame in range(frames):
        _scan(STEP_M * frame).tofile(drive / "velodyne_points" / "data" / f"{frame:010d}.bin")
    (drive.parent / "calib_cam_to_cam.txt").write_text(
        "S_rect_02: 1242 375\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 721.5 0 609.6 0 0 721.5 172.9 0 0 0 1 0\n")
    (drive.parent / "calib_velo_to_cam.txt").write_text("R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
    return drive


def test_registration_finds_how_far_the_car_drove():
    register = load_benchmark(SCRIPT).register
    before, after = _scan(0.0)[:, :3].astype(np.float64), _scan(STEP_M)[:, :3].astype(np.float64)
    transform = register(after, before)  # the later scan onto the earlier one: moved STEP_M forward
    np.testing.assert_allclose(transform[:3, 3], [STEP_M, 0.0, 0.0], atol=0.05)
    np.testing.assert_allclose(transform[:3, :3], np.eye(3), atol=0.01)


def test_accumulated_depth_is_denser_than_the_scan_and_scored(tmp_path, tiny_weights):
    drive = _drive(tmp_path / "raw", frames=5)
    done = subprocess.run([sys.executable, str(SCRIPT), "--drive", str(drive), "--neighbours", "2", "--every", "1",
                           "--shares", "0.25", "--weights", str(tiny_weights), "--work", str(tmp_path / "work")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = [line.split(" | ")[0].strip("| ") for line in done.stdout.splitlines()
            if line.startswith("| ") and not line.startswith("| protocol")]
    assert rows == ["scan", "denser 0.25"]
    (scan,) = [read_kitti_depth(p) for p in (tmp_path / "work" / "scan" / "velodyne_raw").glob("*.png")]
    (truth,) = [read_kitti_depth(p) for p in (tmp_path / "work" / "scan" / "groundtruth_depth").glob("*.png")]
    assert scan.shape == (352, 1216) and not ((scan > 0) & (truth > 0)).any()
    assert (truth > 0).sum() > (scan > 0).sum()  # the neighbours' returns fill rows between this scan's rings
    road = (truth > 0)[-60:]  # the bottom rows: the road near the car (and the left wall's foot)
    rows_of = np.nonzero(road)[0] + 352 - 60 + (375 - 352)
    expected = 721.5 * 1.73 / (rows_of + 1 - 172.9)  # a flat road's depth on each row (pixel = round(v) - 1)
    assert np.mean(np.abs(truth[-60:][road] / expected - 1) < 0.05) > 0.97
    # the front wall seen from frame 2, 25 - 2 x STEP_M ahead (unregistered, the neighbours' returns of it would
    # lie up to 2 x STEP_M off): registered, they lie on it
    wall = (truth > 23) & (truth < 26)
    assert wall.sum() > 1000 and np.mean(np.abs(truth[wall] - (25.0 - 2 * STEP_M)) < 0.1) > 0.95
    bad = subprocess.run([sys.executable, str(SCRIPT), "--drive", str(drive), "--neighbours", "3"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "fewer than the 7" in bad.stderr
    missing = subprocess.run([sys.executable, str(SCRIPT), "--drive", str(tmp_path / "nothing")], capture_output=True, text=True)
    assert missing.returncode == 2 and "no velodyne_points/data/" in missing.stderr


def test_views_count_the_scans_that_see_a_return():
    import torch

    views = load_benchmark(SCRIPT).views
    accumulated = torch.zeros(1, 1, 20, 20)
    accumulated[0, 0, 5, 5] = 10.0   # a wall every scan sees
    accumulated[0, 0, 12, 12] = 8.0  # where one scan saw a car that has moved on since
    scans = []
    for k in range(5):
        depth = torch.zeros(1, 1, 20, 20)
        depth[0, 0, 5 + k % 2, 6] = 10.2  # within 5 % and the 5 x 5 window
        if k == 0:
            depth[0, 0, 12, 12] = 8.0
        else:
            depth[0, 0, 12, 12] = 20.0  # the others see the wall behind it
        scans.append(depth)
    count = views(accumulated, scans)
    assert count[0, 0, 5, 5] == 5 and count[0, 0, 12, 12] == 1
