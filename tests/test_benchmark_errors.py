"""The benchmark scripts answer bad input with one line and exit status 2, as the depthmt commands do."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthcli.io import write_kitti_depth

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
pytestmark = pytest.mark.skipif(not BENCHMARKS.is_dir(), reason="benchmarks/ is not part of an installed package")


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True)


def _one_line(done: subprocess.CompletedProcess, *words: str) -> None:
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert all(word in lines[0] for word in words), lines[0]


@pytest.mark.parametrize("script", ["dense_input.py", "ring_subsets.py"])
def test_a_folder_without_ground_truth_is_named(tmp_path, script):
    _one_line(_run(script, str(tmp_path)), str(tmp_path / "groundtruth_depth"), "val_selection_cropped")


def test_missing_weights_are_named(tmp_path):
    val = tmp_path / "val"
    (val / "groundtruth_depth").mkdir(parents=True)
    write_kitti_depth(val / "groundtruth_depth" / "f0_groundtruth_depth_image_02.png",
                      np.full((16, 32), 10.0, dtype=np.float32))
    missing = tmp_path / "no-such.pt"
    _one_line(_run("dense_input.py", str(val), "--weights", str(missing)), str(missing), "not found")
