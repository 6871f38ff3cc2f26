"""benchmarks/ring_subsets.py end to end: thinned rings in, the reach scored on and between the rings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthcli.io import write_kitti_depth

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "ring_subsets.py"
pytestmark = pytest.mark.skipif(not SCRIPT.is_file(), reason="benchmarks/ is not part of an installed package")


def _rows(stdout: str) -> dict[str, list[tuple[float, float]]]:
    rows = {}
    for line in stdout.splitlines():
        cells = line.strip("| ").split(" | ")
        if line.startswith("| ") and "/" in cells[-1]:
            rows[cells[0]] = [tuple(float(x) for x in cell.split(" / ")) for cell in cells[1:]]
    return rows


def test_the_reach_is_exact_on_a_plane_where_dg_is_not(tmp_path, tiny_weights):
    val = tmp_path / "val"
    annotated = np.full((48, 128), 20.0, dtype=np.float32)  # a wall 20 m away, measured everywhere
    scan = np.zeros_like(annotated)
    scan[2::4, ::2] = annotated[2::4, ::2]  # its laser rings: every 4th row, a return every 2nd pixel
    for folder in ("velodyne_raw", "groundtruth_depth"):
        (val / folder).mkdir(parents=True)
    for frame in range(2):
        write_kitti_depth(val / "velodyne_raw" / f"f{frame}_velodyne_raw_image_02.png", scan)
        write_kitti_depth(val / "groundtruth_depth" / f"f{frame}_groundtruth_depth_image_02.png", annotated)
    done = subprocess.run([sys.executable, str(SCRIPT), str(val), "--share", "0.25", "--reach", "0,4",
                           "--weights", str(tiny_weights)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = _rows(done.stdout)
    assert list(rows) == ["DG alone (--no-bracket)", "brackets only", "reach 4 px"]
    assert all(len(cells) == 2 for cells in rows.values())  # on the rings, between them
    (dg_on, _), (brackets_on, _), (reach_on, reach_between) = rows.values()
    assert reach_on[1] < brackets_on[1] < dg_on[1]  # MAE on the rings: each fill takes more pixels from the plane
    assert reach_between[1] > 0  # between the rings no return is within reach: DG's answer stays
