"""benchmarks/real_lidars.py end to end: a raw scan thinned to coarser LiDARs' rings, scored on the rest of it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthcli.io import read_kitti_depth, write_rgb

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "real_lidars.py"
pytestmark = pytest.mark.skipif(not SCRIPT.is_file(), reason="benchmarks/ is not part of an installed package")
ELEVATIONS_DEG = np.linspace(2.0, -24.8, 64)  # an HDL-64E's 64 lasers, top first
STEP_DEG = 0.09


def _scan() -> np.ndarray:
    """A 64-ring scan in firing order (ring by ring, each a full turn): a flat road 1.73 m below and a wall 20 m ahead."""
    azimuth = np.radians(np.arange(-180.0, 180.0, STEP_DEG))
    rings = []
    for elevation in np.radians(ELEVATIONS_DEG):
        road = np.where(elevation < 0, 1.73 / np.sin(-min(elevation, -1e-6)), np.inf)
        wall = np.where(np.cos(azimuth) > 0.1, 20.0 / (np.cos(elevation) * np.maximum(np.cos(azimuth), 0.1)), np.inf)
        distance = np.minimum(road, wall)
        seen = np.isfinite(distance) & (distance < 120)
        d, a = distance[seen], azimuth[seen]
        rings.append(np.stack([d * np.cos(elevation) * np.cos(a), d * np.cos(elevation) * np.sin(a),
                               d * np.sin(elevation), np.ones_like(d)], axis=1))
    return np.concatenate(rings).astype(np.float32)


def _sets(root: Path, names: list[str]) -> Path:
    """What ../shared/realval/build.py writes that the benchmark reads: manifest.json, the split, the raw drives."""
    split = []
    for index, _ in enumerate(names):
        date = f"2000_01_{index + 1:02d}"
        drive = root / "estimation" / "kitti_raw" / date / f"{date}_drive_{index + 1:04d}_sync"
        (drive / "velodyne_points" / "data").mkdir(parents=True)
        (drive / "image_02" / "data").mkdir(parents=True)
        _scan().tofile(drive / "velodyne_points" / "data" / "0000000000.bin")
        write_rgb(drive / "image_02" / "data" / "0000000000.png", np.full((375, 1242, 3), 90, np.uint8))
        (drive.parent / "calib_cam_to_cam.txt").write_text(
            "S_rect_02: 1242 375\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 721.5 0 609.6 0 0 721.5 172.9 0 0 0 1 0\n")
        (drive.parent / "calib_velo_to_cam.txt").write_text("R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
        split.append(f"{date}/{date}_drive_{index + 1:04d}_sync 0000000000 l")
    (root / "estimation" / "split.txt").write_text("\n".join(split) + "\n")
    (root / "manifest.json").write_text(json.dumps([{"frame": n, "protocol": "estimation"} for n in names]))
    return root


def test_scans_thinned_to_each_pattern_are_scored_on_the_rest_of_the_scan(tmp_path, tiny_weights):
    sets = _sets(tmp_path / "sets", ["frame_a", "frame_b"])
    done = subprocess.run([sys.executable, str(SCRIPT), "--sets", str(sets), "--frames", "frame_b", "--weights",
                           str(tiny_weights), "--work", str(tmp_path / "work")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("| `")]
    assert [row.split("`")[1] for row in rows] == ["vlp-32c-like", "vlp-16-like"]
    assert all(len(row.strip("| ").split(" | ")) == 7 for row in rows)  # 4 fills, the model, its ratio
    counts = {}
    for pattern in ("vlp-32c-like", "vlp-16-like"):
        folder = tmp_path / "work" / pattern
        (scan,) = [read_kitti_depth(p) for p in (folder / "velodyne_raw").glob("*.png")]
        (truth,) = [read_kitti_depth(p) for p in (folder / "groundtruth_depth").glob("*.png")]
        assert scan.shape == truth.shape == (352, 1216) and "frame_b" in next((folder / "image").glob("*")).name
        assert not ((scan > 0) & (truth > 0)).any()  # disjoint: only held-out returns are scored
        lines = [row for row in range(scan.shape[0]) if (scan[row] > 0).sum() > 50]
        counts[pattern] = ((scan > 0).sum(), (truth > 0).sum(), len(lines))
    # a quarter of the rings (and half of their returns) against a half: half as many returns and scan lines
    (in32, gt32, lines32), (in16, gt16, lines16) = counts.values()
    assert 0.4 < in16 / in32 < 0.6 and gt16 > gt32 and lines16 < lines32
    bad = subprocess.run([sys.executable, str(SCRIPT), "--sets", str(sets), "--frames", "frame_c"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "no such frame(s) ['frame_c']" in bad.stderr
    unbuilt = subprocess.run([sys.executable, str(SCRIPT), "--sets", str(tmp_path / "nothing")], capture_output=True, text=True)
    assert unbuilt.returncode != 0 and "build the sets first" in unbuilt.stderr and "Traceback" not in unbuilt.stderr
