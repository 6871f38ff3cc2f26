"""benchmarks/real_cameras.py: real frames re-imaged as other cameras, their calibration following the image."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthcli.io import read_calib_file
from tests.helpers import CX, CY, DATE, FX, HEIGHT, WIDTH, drive_name, load_benchmark

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "real_cameras.py"
pytestmark = pytest.mark.skipif(not SCRIPT.is_file(), reason="benchmarks/ is not part of an installed package")



@pytest.mark.parametrize("zoom", [2.0, 1.5, 0.5])
def test_the_moved_calibration_projects_onto_the_reimaged_image(zoom):
    reimage = load_benchmark(SCRIPT).reimage
    projection = np.array([[FX, 0, CX, 0], [0, FX, CY, 0], [0, 0, 1, 0]], float)
    point = np.array([1.5, 0.8, 10.0, 1.0])  # camera coordinates; projects to 1-based (u, v)
    u, v, w = projection @ point
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    image[int(round(v / w)) - 1, int(round(u / w)) - 1] = 255  # pixel = round(u, v) - 1, as depthcli.projection
    seen, warp = reimage(image, CX, CY, zoom)
    u2, v2, w2 = warp @ projection @ point
    row, column = np.unravel_index(np.argmax(seen[..., 0]), seen.shape[:2])
    assert abs(row - (v2 / w2 - 1)) <= 1.0 and abs(column - (u2 / w2 - 1)) <= 1.0
    assert w2 == pytest.approx(w)  # depth is unchanged
    if zoom >= 1:  # a longer lens at the same image size: the principal point stays where it was
        assert seen.shape[:2] == (HEIGHT, WIDTH)
        np.testing.assert_allclose((warp @ projection)[:2, 2], [CX, CY], atol=zoom)
        assert (warp @ projection)[0, 0] == pytest.approx(FX * zoom)


def _tree(raw: Path, frames: int = 2) -> str:
    """A raw tree of KITTI's focal length at a small size: a wall 10 m ahead fills the view of each frame."""
    date = raw / DATE
    date.mkdir(parents=True)
    fx = 721.5377
    (date / "calib_cam_to_cam.txt").write_text(
        f"S_rect_02: {WIDTH}.0 {HEIGHT}.0\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
        f"P_rect_02: {fx} 0 {CX} 0 0 {fx} {CY} 0 0 0 1 0\n")
    (date / "calib_velo_to_cam.txt").write_text("R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
    side, up = np.meshgrid(np.linspace(-0.8, 0.8, 400), np.linspace(-0.4, 0.4, 200))
    wall = np.stack([np.full(side.size, 10.0), side.ravel(), up.ravel(), np.ones(side.size)], 1).astype(np.float32)
    lines = []
    for frame in range(frames):
        drive = date / drive_name(1)
        (drive / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
        (drive / "image_02" / "data").mkdir(parents=True, exist_ok=True)
        wall.tofile(drive / "velodyne_points" / "data" / f"{frame:010d}.bin")
        image = np.random.default_rng(frame).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
        cv2.imwrite(str(drive / "image_02" / "data" / f"{frame:010d}.png"), image)
        lines.append(f"{DATE}/{drive_name(1)} {frame:010d} l")
    return "\n".join(lines) + "\n"


def test_each_camera_is_scored_with_and_without_its_focal_length(tmp_path, tiny_weights):
    (tmp_path / "sets" / "estimation").mkdir(parents=True)
    split = _tree(tmp_path / "sets" / "estimation" / "kitti_raw")
    (tmp_path / "sets" / "estimation" / "split.txt").write_text(split)
    done = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "sets"), "--weights", str(tiny_weights),
                           "--zooms", "1,1.5,0.5", "--work", str(tmp_path / "work")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("| x")]
    assert [row.split(" | ")[0] for row in rows[::2]] == [  # each camera's focal length and image size
        f"| x1: fx 722 px, {WIDTH} x {HEIGHT}", f"| x1.5: fx 1082 px, {WIDTH} x {HEIGHT}",
        f"| x0.5: fx 361 px, {WIDTH // 2} x {HEIGHT // 2}"]
    assert len(rows) == 6 and [r.split(" | ")[1] for r in rows] == ["given", "not given (KITTI assumed)"] * 3
    abs_rel = [float(r.split(" | ")[2]) for r in rows]
    assert all(0 < a < 10 for a in abs_rel)
    # zoom 1 is the camera itself: the same pixels and calibration
    original = tmp_path / "sets" / "estimation" / "kitti_raw" / DATE
    same = tmp_path / "work" / "zoom_1" / DATE
    for frame in ("0000000000.png", "0000000001.png"):
        np.testing.assert_array_equal(cv2.imread(str(same / drive_name(1) / "image_02" / "data" / frame)),
                                      cv2.imread(str(original / drive_name(1) / "image_02" / "data" / frame)))
    np.testing.assert_allclose(read_calib_file(same / "calib_cam_to_cam.txt")["P_rect_02"],
                               read_calib_file(original / "calib_cam_to_cam.txt")["P_rect_02"])
    assert (tmp_path / "work" / "zoom_1.5").is_dir()
    again = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "sets"), "--weights", str(tiny_weights),
                            "--zooms", "1.5", "--work", str(tmp_path / "work")], capture_output=True, text=True)
    assert again.returncode == 0 and again.stdout.splitlines()[-2:] == done.stdout.splitlines()[-4:-2]  # reused
    (tmp_path / "sets" / "estimation" / "split.txt").write_text(split.splitlines()[0] + "\n")
    other = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "sets"), "--weights", str(tiny_weights),
                            "--work", str(tmp_path / "work")], capture_output=True, text=True)
    assert other.returncode != 0 and "holds another set of frames" in other.stderr
    bad = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "sets"), "--zooms", "9"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--zooms 9" in bad.stderr
    missing = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "nothing")], capture_output=True, text=True)
    assert missing.returncode == 2 and "no estimation/kitti_raw/" in missing.stderr
