"""Other cameras: focal lengths from intrinsics files, the canonical-camera resize, the CLI options."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.errors import InputError
from depthcli.framing import Framing
from depthcli.imgproc import resize_depth, resize_rgb
from depthcli.inference import load_model
from depthcli.intrinsics import canonical_scale, read_focal_length
from depthcli.sensors import KITTI_FX
from tests.helpers import write_rgb_png


def test_focal_length_from_k_files_and_kitti_calibrations(tmp_path):
    (tmp_path / "k.txt").write_text("721.5377 0 596.5593 0 721.5377 149.854 0 0 1\n")
    assert read_focal_length(tmp_path / "k.txt") == pytest.approx(721.5377)
    (tmp_path / "raw.txt").write_text("calib_time: x\nS_rect_02: 1242 375\n"
                                      "P_rect_02: 707.0 0 604 45 0 707.0 180 0 0 0 1 0\n")
    assert read_focal_length(tmp_path / "raw.txt") == 707.0
    (tmp_path / "object.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP2: 718.3 0 600 44 0 718.3 185 0 0 0 1 0\n")
    assert read_focal_length(tmp_path / "object.txt") == pytest.approx(718.3)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(InputError, match="no focal length"):
        read_focal_length(tmp_path / "bad.txt")
    with pytest.raises(InputError, match="not found"):
        read_focal_length(tmp_path / "missing.txt")


def test_canonical_scale_maps_to_kitti_focal_length_and_refuses_nonsense():
    assert canonical_scale(None) == 1.0 and canonical_scale(KITTI_FX) == pytest.approx(1.0)
    assert canonical_scale(2 * KITTI_FX) == pytest.approx(0.5)
    for bad in (0.0, -5.0, 1.0, float("nan")):
        with pytest.raises(InputError):
            canonical_scale(bad)


def test_estimate_with_another_focal_length_runs_at_kitti_scale_and_returns_full_size(tiny_weights, tmp_path):
    rgb = write_rgb_png(tmp_path / "a.png", 48, 80)
    predictor = load_model(str(tiny_weights), "cpu", "fp32")
    out = predictor.estimate([rgb], fx=2 * KITTI_FX)[0]
    assert out.shape == (48, 80)
    # the same as resizing to half size (KITTI's focal length), framing it as KITTI's camera would
    # (principal point at the image centre), estimating the crops, composing and resizing back
    half = resize_rgb(rgb, 0.5)
    framing = Framing.of(half.shape[0], (47 / 2 + 0.5) * 0.5 - 0.5)  # pixel centres: (y + 0.5) * s - 0.5
    crops = [predictor.estimate([crop])[0] for crop in framing.crops(half)]
    manual = resize_depth(framing.compose(crops), (48, 80))
    np.testing.assert_allclose(out, manual, rtol=1e-5)
    assert not np.allclose(out, predictor.estimate([rgb])[0])


def test_cli_intrinsics_folder_fails_only_the_image_without_a_file(tiny_weights, tmp_path):
    images, calib = tmp_path / "img", tmp_path / "intrinsics"
    for name in ("a", "b", "c"):
        write_rgb_png(images / f"{name}.png", 40, 64)
    calib.mkdir()
    (calib / "a.txt").write_text(f"{2 * KITTI_FX} 0 32 0 {2 * KITTI_FX} 20 0 0 1\n")
    (calib / "b.txt").write_text(f"{KITTI_FX} 0 32 0 {KITTI_FX} 20 0 0 1\n")
    runner = CliRunner()
    result = runner.invoke(main, ["estimate", str(images), "-o", str(tmp_path / "out"), "--weights", str(tiny_weights),
                                  "--intrinsics", str(calib)])
    assert result.exit_code == 1, result.output
    assert "c.txt" in result.output and "not found" in result.output
    assert (tmp_path / "out" / "a.png").exists() and (tmp_path / "out" / "b.png").exists()
    assert not (tmp_path / "out" / "c.png").exists()
    result = runner.invoke(main, ["estimate", str(images), "-o", str(tmp_path / "o2"), "--weights", str(tiny_weights),
                                  "--fx", "-3"])
    assert result.exit_code != 0 and "focal length" in result.output
