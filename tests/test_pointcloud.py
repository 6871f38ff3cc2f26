"""Point clouds: back-projection known values, the PLY bytes parsed back with numpy, --format ply as a user runs it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import depthcli
from depthcli import plyio
from depthcli.cli import main
from depthcli.pointcloud import Camera, depth_to_points, point_colors
from depthcli.sensors import KITTI_FX
from tests.helpers import write_rgb_png, write_sparse_png

PLY_TYPES = {"float": "<f4", "uchar": "u1"}


def read_ply(path: Path) -> tuple[list[str], np.ndarray]:
    """A binary little-endian PLY's header lines and vertex records, parsed with numpy alone."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    fields = [(line.split()[2], PLY_TYPES[line.split()[1]]) for line in header if line.startswith("property ")]
    count = int(next(line for line in header if line.startswith("element vertex ")).split()[2])
    vertex = np.frombuffer(data[end:], dtype=fields)
    assert len(vertex) == count
    return header, vertex


def back_project(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The pinhole model written out pixel by pixel, as the reference."""
    points = []
    for v in range(depth_m.shape[0]):
        for u in range(depth_m.shape[1]):
            z = float(depth_m[v, u])
            if np.isfinite(z) and z > 0:
                points.append(((u - cx) * z / fx, (v - cy) * z / fy, z))
    return np.array(points, np.float32).reshape(-1, 3)


def test_known_values_and_invalid_pixels_skipped():
    depth_m = np.array([[2.0, 0.0, 4.0], [np.nan, 1.0, -1.0]], np.float32)
    points = depth_to_points(depth_m, fx=2.0, fy=4.0, cx=1.0, cy=0.0)
    np.testing.assert_allclose(points, [[-1.0, 0.0, 2.0], [2.0, 0.0, 4.0], [0.0, 0.25, 1.0]])
    assert points.dtype == np.float32
    # defaults: fy = fx, principal point at the image centre ((W - 1) / 2, (H - 1) / 2)
    np.testing.assert_allclose(depth_to_points(depth_m, 2.0), back_project(depth_m, 2.0, 2.0, 1.0, 0.5))
    assert depthcli.depth_to_points is depth_to_points
    assert depth_to_points(np.zeros((4, 5)), 10.0).shape == (0, 3)


def test_colours_follow_the_points():
    rng = np.random.default_rng(0)
    depth_m = rng.uniform(1, 50, (6, 7)).astype(np.float32)
    depth_m[2, 3] = 0
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    colors = point_colors(depth_m, rgb)
    assert colors.shape == (41, 3) and colors.dtype == np.uint8
    np.testing.assert_array_equal(colors[0], rgb[0, 0])
    np.testing.assert_array_equal(colors[-1], rgb[5, 6])
    with pytest.raises(ValueError, match="match the depth map"):
        point_colors(depth_m, rgb[:5])


@pytest.mark.parametrize("bad", [0.0, -3.0, float("nan")])
def test_bad_focal_length_is_refused(bad):
    with pytest.raises(ValueError, match="positive"):
        depth_to_points(np.ones((2, 2)), bad)


def test_ply_round_trip_and_header(tmp_path):
    rng = np.random.default_rng(1)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    colors = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    assert plyio.write_ply(tmp_path / "a.ply", points, colors, comment="camera frame\nfx 1")
    header, vertex = read_ply(tmp_path / "a.ply")
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    assert header[2:4] == ["comment camera frame", "comment fx 1"]
    assert header[4:] == ["element vertex 50", "property float x", "property float y", "property float z",
                          "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    np.testing.assert_array_equal(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1), points)
    np.testing.assert_array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1), colors)
    assert not plyio.write_ply(tmp_path / "a.ply", points[:3])  # never over a finished file unasked
    assert plyio.write_ply(tmp_path / "b.ply", points[:0])
    assert read_ply(tmp_path / "b.ply")[0][-5:] == ["element vertex 0", "property float x", "property float y",
                                                   "property float z", "end_header"]


def test_estimate_ply_matches_the_depth_map_and_the_image(tmp_path, tiny_weights):
    images = tmp_path / "img"
    rgb = write_rgb_png(images / "frame.png", 30, 40, 3)
    calib = tmp_path / "K.txt"
    calib.write_text("700 0 18.5 0 720 12.25 0 0 1\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["estimate", str(images), "-o", str(out), "--weights", str(tiny_weights),
                                       "--format", "npy", "--format", "ply", "--intrinsics", str(calib)])
    assert result.exit_code == 0, result.output
    depth_m = np.load(out / "frame.npy")
    header, vertex = read_ply(out / "frame.ply")
    assert "property uchar red" in header and len(vertex) == depth_m.size  # estimate: every pixel valid
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], 1)
    np.testing.assert_allclose(xyz, back_project(depth_m, 700, 720, 18.5, 12.25), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1), rgb.reshape(-1, 3))


def test_complete_ply_default_camera_is_kittis_with_the_image_centre(tmp_path, tiny_weights):
    write_sparse_png(tmp_path / "lidar" / "0000000005.png", 24, 36, 1)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["complete", str(tmp_path / "lidar"), "-o", str(out), "--weights",
                                       str(tiny_weights), "--format", "npy", "--format", "ply"])
    assert result.exit_code == 0, result.output
    header, vertex = read_ply(out / "0000000005.ply")
    assert "property uchar red" not in header  # no image to colour from
    assert f"comment fx {KITTI_FX:g} fy {KITTI_FX:g} cx 17.5 cy 11.5 px" in header
    depth_m = np.load(out / "0000000005.npy")
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], 1)
    np.testing.assert_allclose(xyz, back_project(depth_m, KITTI_FX, KITTI_FX, 17.5, 11.5), rtol=1e-5, atol=1e-6)


def test_complete_takes_fx_and_a_missing_intrinsics_file_fails_that_input_alone(tmp_path, tiny_weights):
    lidar, calib = tmp_path / "lidar", tmp_path / "intrinsics"
    write_sparse_png(lidar / "a.png", 20, 30, 1)
    write_sparse_png(lidar / "b.png", 20, 30, 2)
    calib.mkdir()
    (calib / "a.txt").write_text("500 0 14.5 0 500 9.5 0 0 1\n")
    runner = CliRunner()
    result = runner.invoke(main, ["complete", str(lidar), "-o", str(tmp_path / "o1"), "--weights", str(tiny_weights),
                                  "--format", "ply", "--intrinsics", str(calib)])
    assert result.exit_code == 1 and "b.txt" in result.output and "Traceback" not in result.output
    assert (tmp_path / "o1" / "a.ply").exists() and not (tmp_path / "o1" / "b.ply").exists()
    result = runner.invoke(main, ["complete", str(lidar), "-o", str(tmp_path / "o2"), "--weights", str(tiny_weights),
                                  "--format", "ply", "--fx", "360"])
    assert result.exit_code == 0, result.output
    assert "comment fx 360 fy 360 cx 14.5 cy 9.5 px" in read_ply(tmp_path / "o2" / "b.ply")[0]


def test_camera_defaults():
    assert Camera(100.0).resolved(10, 20) == (100.0, 100.0, 9.5, 4.5)
    assert Camera(100.0, 90.0, 3.0, 4.0).resolved(10, 20) == (100.0, 90.0, 3.0, 4.0)
