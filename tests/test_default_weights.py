"""The shipped default weights: registered, present in the package, verified, and working on the examples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import complete, estimate, io
from depthcli import weights as W
from depthcli.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_default_is_registered_shipped_and_verified():
    manifest = W.Manifest.load()
    assert manifest.default is not None
    entry = manifest.entries[manifest.default]
    path = W.locate(entry)
    assert path is not None and path.parent == W.PACKAGE_CHECKPOINTS
    W.verify_file(path, entry.sha256, entry.size)
    assert entry.size < 25_000_000 and entry.license and entry.trained_on
    assert {"estimate", "complete"} <= set(entry.metrics)


@pytest.mark.skipif(not (EXAMPLES / "rgb").is_dir(), reason="examples/ is not part of an installed package")
def test_default_runs_on_the_examples(tmp_path):
    frame = sorted((EXAMPLES / "rgb").glob("*.png"))[0]
    depth_m = estimate(frame, device="cpu")
    assert depth_m.shape == io.read_rgb(frame).shape[:2]
    assert np.isfinite(depth_m).all() and 1.0 < np.median(depth_m) < 80.0
    lidar = EXAMPLES / "velodyne_raw" / frame.name
    sparse_m = io.read_kitti_depth(lidar)
    hit = sparse_m > 0
    np.testing.assert_array_equal(complete(lidar, device="cpu")[hit], sparse_m[hit])  # returns kept
    # DG's own answer at the returns stays close to the measurement (small-synth: ~6 %; small-synth-fill
    # ~1.3 %; small-scanfit 0.6-0.8 %, 7-8 cm; small-between 0.004-0.005 %, 0.5-0.6 mm median on the three example scans)
    dense_m = complete(lidar, device="cpu", keep_input=False)
    assert np.median(np.abs(dense_m[hit] - sparse_m[hit]) / sparse_m[hit]) < 0.005
    assert np.median(np.abs(dense_m[hit] - sparse_m[hit])) < 0.05  # the 5 cm
    result = CliRunner().invoke(main, ["estimate", str(EXAMPLES / "rgb"), "-o", str(tmp_path), "-q"])
    assert result.exit_code == 0, result.output
    assert len(list(tmp_path.glob("*.png"))) == len(list((EXAMPLES / "rgb").glob("*.png")))


@pytest.mark.skipif(not (EXAMPLES / "velodyne_raw").is_dir(), reason="examples/ is not part of an installed package")
def test_default_completion_does_not_move_when_the_input_density_changes():
    sparse_m = io.read_kitti_depth(EXAMPLES / "velodyne_raw" / "0000000011.png")
    dense_m = complete(sparse_m, device="cpu")
    rng = np.random.default_rng(0)
    # far denser than a scan: a share of its own completion (small-synth moved by 48 % at 20 %)
    for share in (0.05, 0.2, 0.5):
        denser = np.where(rng.random(dense_m.shape) < share, dense_m, 0.0).astype(np.float32)
        again = complete(denser, device="cpu", keep_input=False)
        assert np.median(np.abs(again - dense_m) / dense_m) < 0.03, share
    # sparser: half of the scan's returns
    half = np.where(rng.random(sparse_m.shape) < 0.5, sparse_m, 0.0).astype(np.float32)
    assert np.median(np.abs(complete(half, device="cpu") - dense_m) / dense_m) < 0.03
    # above the top ring (row 134 of this 375-row frame) DG carries its answer up: 31 % of those
    # pixels were < 0.5 m before it did; now the smallest is 9.1 m
    above = dense_m[: np.argmax((sparse_m > 0).any(axis=1))]
    assert above.size > 0 and above.min() > 5.0
