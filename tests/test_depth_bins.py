"""benchmarks/depth_bins.py: the road / rest split of --by-surface, and the script end to end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthcli.road import road_depth
from depthcli.sensors import KITTI_CY, KITTI_FX
from tests.helpers import DATE, drive_name, load_benchmark, make_raw_drive

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "depth_bins.py"
pytestmark = pytest.mark.skipif(not SCRIPT.is_file(), reason="benchmarks/ is not part of an installed package")



def test_a_flat_road_is_road_and_a_wall_above_it_is_the_rest():
    bins = load_benchmark(SCRIPT)
    road = np.broadcast_to(road_depth(375, KITTI_FX, KITTI_CY, 1.65)[:, None], (375, 40)).copy()
    below = np.arange(375) > KITTI_CY + 5
    assert bins.on_road(road, KITTI_FX, KITTI_CY)[below].all()
    assert bins.on_road(road * 1.1, KITTI_FX, KITTI_CY)[below].all()  # within 15 %
    assert not bins.on_road(road * 1.2, KITTI_FX, KITTI_CY).any()
    wall = np.full((375, 40), 10.0)  # 10 m ahead: road where the row's road depth r has 0.85 < 10 / r < 1.15
    rows = np.nonzero(bins.on_road(wall, KITTI_FX, KITTI_CY).all(axis=1))[0]
    top, bottom = (KITTI_CY + KITTI_FX * 1.65 * k / 10.0 for k in (0.85, 1.15))
    assert top <= rows.min() < top + 1 and bottom - 1 < rows.max() <= bottom and len(rows) == np.ptp(rows) + 1


def test_by_surface_prints_each_bin_in_two_parts_whose_shares_sum_to_one(tmp_path):
    raw = tmp_path / "sets" / "estimation" / "kitti_raw"
    make_raw_drive(raw, frames=((1, 5),), wall_m=12.0)
    split = tmp_path / "list.txt"
    split.write_text(f"{DATE}/{drive_name(1)} 0000000005 l\n")
    done = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "sets"), "--split-file", str(split),
                           "--by-surface"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("| ") and " m, " in line]
    assert len(rows) == 10 and rows[0].startswith("| 0-8 m, road |") and rows[3].startswith("| 8-15 m, the rest |")
    shares = [float(cells[-1]) for cells in (r.strip("| ").split(" | ") for r in rows) if cells[-1] != "-"]
    assert sum(shares) == pytest.approx(1.0, abs=0.02)
    counts = {r.split(" | ")[0][2:]: int(r.split(" | ")[1]) for r in rows}
    assert counts["8-15 m, the rest"] > counts["8-15 m, road"] > 0  # the wall, and the rows it meets the road


def test_by_prediction_bins_by_the_answer_and_names_the_smallest(tmp_path):
    raw = tmp_path / "sets" / "estimation" / "kitti_raw"
    make_raw_drive(raw, frames=((1, 5),), wall_m=12.0)
    split = tmp_path / "list.txt"
    split.write_text(f"{DATE}/{drive_name(1)} 0000000005 l\n")
    command = [sys.executable, str(SCRIPT), str(tmp_path / "sets"), "--split-file", str(split)]
    done = subprocess.run(command + ["--by-prediction"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = [line.strip("| ").split(" | ") for line in done.stdout.splitlines() if line.startswith("| ") and " m |" in line]
    assert [cells[0] for cells in rows] == ["0-5 m", "5-8 m", "8-15 m", "15-25 m", "25-40 m", "40-80 m"]
    pixels = sum(int(cells[1]) for cells in rows)
    by_truth = subprocess.run(command, capture_output=True, text=True)
    assert pixels == sum(int(line.split(" | ")[1]) for line in by_truth.stdout.splitlines()
                         if line.startswith("| ") and " m |" in line)  # the same pixels, binned otherwise
    smallest = [line for line in done.stdout.splitlines() if line.startswith("smallest prediction ")]
    assert len(smallest) == 1 and "of the true depths are nearer" in smallest[0]
    both = subprocess.run(command + ["--by-prediction", "--by-surface"], capture_output=True, text=True)
    assert both.returncode == 2 and "give one" in both.stderr
