"""Bad input on the inference and evaluation surfaces: EXIF orientation, eval pairing, per-image
focal lengths, the pixel limit after the canonical-camera resize, unwritable output files."""

from __future__ import annotations

import io as _io
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image, ImageOps

from depthcli import io
from depthcli.augment import StylePhotos
from depthcli.cli import main
from depthcli.io import write_kitti_depth
from depthcli.sensors import KITTI_FX
from tests.helpers import make_val_selection, write_rgb_png


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def error_lines(result) -> list[str]:
    assert "Traceback" not in result.output, result.output
    return [line for line in result.output.splitlines() if line.startswith("error:")]


# ----------------------------------------------------------------------------- EXIF orientation


def _marked_rgb() -> np.ndarray:
    """20 x 30, a white block at the top left and a blue right edge: every turn looks different."""
    rgb = np.full((20, 30, 3), 60, np.uint8)
    rgb[:6, :9] = 255
    rgb[:, -4:] = (0, 0, 220)
    return rgb


def _jpeg(rgb: np.ndarray, orientation: int) -> bytes:
    image = Image.fromarray(rgb)
    exif = image.getexif()
    exif[0x0112] = orientation
    buffer = _io.BytesIO()
    image.save(buffer, "JPEG", exif=exif, quality=98)
    return buffer.getvalue()


@pytest.mark.parametrize("orientation", range(1, 9))
def test_jpeg_exif_orientation_is_applied_on_read_as_exif_transpose_does(tmp_path, orientation):
    data = _jpeg(_marked_rgb(), orientation)
    path = tmp_path / f"o{orientation}.jpg"
    path.write_bytes(data)
    want = np.asarray(ImageOps.exif_transpose(Image.open(_io.BytesIO(data))).convert("RGB")).astype(int)
    for got in (io.read_rgb(path), io.decode_rgb(data, "x"), io.rgb_from_pil(Image.open(path))):
        assert got.shape == want.shape
        assert np.abs(got.astype(int) - want).mean() < 2.0  # the same pixels, up to the JPEG decoders
    upright = io.read_rgb(path)
    assert upright.shape == ((30, 20, 3) if orientation >= 5 else (20, 30, 3))
    assert io.exif_orientation(data) == orientation


def test_estimate_and_style_photos_see_the_upright_image(tmp_path, tiny_weights):
    photos = tmp_path / "in"
    photos.mkdir()
    big = cv2.resize(_marked_rgb(), (120, 80), interpolation=cv2.INTER_NEAREST)
    (photos / "portrait.jpg").write_bytes(_jpeg(big, 6))  # stored 120 x 80, shown 80 x 120
    result = run("estimate", photos, "-o", tmp_path / "out", "--weights", tiny_weights)
    assert result.exit_code == 0, result.output
    depth = cv2.imread(str(tmp_path / "out" / "portrait.png"), cv2.IMREAD_UNCHANGED)
    assert depth.shape == (120, 80)
    assert StylePhotos(photos).photo(0).shape == (120, 80, 3)


def test_a_png_without_exif_and_a_damaged_exif_block_read_as_stored():
    rgb = _marked_rgb()
    assert io.exif_orientation(cv2.imencode(".png", rgb)[1].tobytes()) == 1
    data = bytearray(_jpeg(rgb, 6))
    start = data.index(b"Exif")
    data[start + 6:start + 14] = b"\x00" * 8  # the TIFF header of the EXIF block zeroed
    assert io.decode_rgb(bytes(data), "x").shape == (20, 30, 3)


# ----------------------------------------------------------------------------- eval pairing and nothing scored


def _depth_folders(tmp_path: Path, pred_names, gt_names, gt_value: float = 10.0) -> tuple[Path, Path]:
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    for folder, names, value in ((pred, pred_names, 10.0), (gt, gt_names, gt_value)):
        folder.mkdir()
        for number, name in enumerate(names):
            write_kitti_depth(folder / name, np.full((20, 30), value + number * (name == "f9.png")))
    return pred, gt


def test_eval_estimate_pairs_by_name_or_refuses_naming_the_unpaired(tmp_path):
    pred, gt = _depth_folders(tmp_path, ["f2.png", "f3.png", "f4.png"], ["f1.png", "f2.png", "f3.png"])
    result = run("eval", "estimate", "--pred", pred, "--gt", gt, "--crop", "none", "--json", tmp_path / "r.json")
    assert result.exit_code == 2
    (line,) = error_lines(result)
    assert "f4.png" in line and "f1.png" in line and "paired by file name" in line
    assert not (tmp_path / "r.json").exists()
    (pred / "f4.png").rename(pred / "f1.png")
    result = run("eval", "estimate", "--pred", pred, "--gt", gt, "--crop", "none", "--json", tmp_path / "r.json")
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "r.json").read_text())["metrics"]["abs_rel"] == 0.0  # identical pairs


@pytest.mark.parametrize("task", ["estimate", "complete"])
def test_all_zero_ground_truth_is_an_error_not_a_score(tmp_path, task):
    pred, gt = _depth_folders(tmp_path, ["a.png", "b.png"], ["a.png", "b.png"], gt_value=0.0)
    result = run("eval", task, "--pred", pred, "--gt", gt, "--json", tmp_path / "r.json")
    assert result.exit_code == 2
    (line,) = error_lines(result)
    assert "nothing scored" in line and "none of its 2 frames has a valid ground-truth pixel" in line
    assert not (tmp_path / "r.json").exists()


def test_a_val_dir_without_groundtruth_is_an_error(tmp_path):
    import shutil

    make_val_selection(tmp_path / "k", count=2)
    base = tmp_path / "k" / "depth_selection" / "val_selection_cropped"
    shutil.rmtree(base / "groundtruth_depth")
    result = run("eval", "complete", "--baseline", "nearest", "--val-dir", base)
    assert result.exit_code == 2
    (line,) = error_lines(result)
    assert "nothing to score" in line and "without groundtruth_depth" in line


# ----------------------------------------------------------------------------- focal lengths and the pixel limit


def test_one_bad_focal_length_in_an_intrinsics_folder_fails_that_image_alone(tmp_path, tiny_weights):
    images, calib = tmp_path / "img", tmp_path / "intrinsics"
    calib.mkdir()
    for name, fx in (("a", 1e12), ("b", KITTI_FX), ("c", float("nan")), ("d", -3.0)):
        write_rgb_png(images / f"{name}.png", 40, 64)
        (calib / f"{name}.txt").write_text(f"{fx} 0 32 0 {fx} 20 0 0 1\n")
    result = run("estimate", images, "-o", tmp_path / "out", "--weights", tiny_weights, "--intrinsics", calib)
    assert result.exit_code == 1, result.output
    lines = error_lines(result)
    assert len(lines) == 3
    for name, problem in (("a", "would resize the image"), ("c", "not a positive number"),
                          ("d", "not a positive number")):
        assert any(str(calib / f"{name}.txt") in line and problem in line for line in lines), (name, lines)
        assert not (tmp_path / "out" / f"{name}.png").exists()
    assert (tmp_path / "out" / "b.png").is_file()


def test_fx_upscaling_counts_against_max_pixels(tmp_path, tiny_weights):
    images = tmp_path / "img"
    write_rgb_png(images / "a.png", 40, 64)  # 2560 px; at fx 180 the network would see 160 x 257
    result = run("estimate", images, "-o", tmp_path / "out", "--weights", tiny_weights, "--fx", "180",
                 "--max-pixels", "10000")
    assert result.exit_code == 1
    (line,) = error_lines(result)
    assert "a.png" in line and "resized by 4.01 for fx 180 px" in line and "MP limit" in line
    assert not (tmp_path / "out" / "a.png").exists()
    result = run("estimate", images, "-o", tmp_path / "ok", "--weights", tiny_weights, "--fx", "1443",
                 "--max-pixels", "10000")  # downscaled by 2: within the limit
    assert result.exit_code == 0, result.output


# ----------------------------------------------------------------------------- unwritable output files


def test_export_into_an_unwritable_place_is_one_line(tmp_path, tiny_weights, monkeypatch):
    import depthcli.cli.common as common
    from depthcli import export as export_module

    (tmp_path / "file.txt").write_text("x")
    result = run("export", "--weights", tiny_weights, "-o", tmp_path / "file.txt" / "m.pt")
    assert result.exit_code == 2 and "file.txt" in error_lines(result)[0]
    result = run("export", "--weights", tiny_weights, "-o", tmp_path)  # a folder: click's usage line
    assert result.exit_code == 2 and "is a directory" in result.output and "Traceback" not in result.output

    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(common.os, "access", lambda path, mode: False if Path(path) == locked else real_access(path, mode))
    result = run("export", "--weights", tiny_weights, "-o", locked / "m.pt")
    assert result.exit_code == 2 and f"{locked} is not writable" in error_lines(result)[0]
    monkeypatch.undo()

    def refuse(path, data, overwrite=False):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(export_module, "atomic_write", refuse)
    result = run("export", "--weights", tiny_weights, "-o", tmp_path / "m.pt")
    assert result.exit_code == 2
    (line,) = error_lines(result)
    assert "cannot write the export (Permission denied)" in line and not (tmp_path / "m.pt").exists()


def test_eval_json_into_an_unwritable_place_is_refused_before_scoring(tmp_path):
    pred, gt = _depth_folders(tmp_path, ["a.png"], ["a.png"])
    (tmp_path / "file.txt").write_text("x")
    result = run("eval", "complete", "--pred", pred, "--gt", gt, "--json", tmp_path / "file.txt" / "r.json")
    assert result.exit_code == 2
    (line,) = error_lines(result)
    assert "file.txt is not a folder" in line and "--json" in line
    assert "RMSE" not in result.output  # refused before any work


def test_synth_into_a_path_under_a_file_is_one_line(tmp_path):
    (tmp_path / "file.txt").write_text("x")
    result = run("synth", tmp_path / "file.txt" / "out", "--scenes", "1", "--frames", "1")
    assert result.exit_code == 2
    (line,) = error_lines(result)
    assert "file.txt" in line and "cannot create the output folder" in line
