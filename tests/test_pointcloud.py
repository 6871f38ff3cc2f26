"""Point clouds: back-projection known values, the PLY bytes parsed back with numpy, --format ply as a user runs it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import depthcli
from depthcli import io
from depthcli.pointcloud import Camera, depth_to_points, point_colors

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
    assert io.write_ply(tmp_path / "a.ply", points, colors, comment="camera frame\nfx 1")
    header, vertex = read_ply(tmp_path / "a.ply")
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    assert header[2:4] == ["comment camera frame", "comment fx 1"]
    assert header[4:] == ["element vertex 50", "property float x", "property float y", "property float z",
                          "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    np.testing.assert_array_equal(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1), points)
    np.testing.assert_array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1), colors)
    assert not io.write_ply(tmp_path / "a.ply", points[:3])  # never over a finished file unasked
    assert io.write_ply(tmp_path / "b.ply", points[:0])
    assert read_ply(tmp_path / "b.ply")[0][-5:] == ["element vertex 0", "property float x", "property float y",
                                                   "property float z", "end_header"]


def test_camera_defaults():
    assert Camera(100.0).resolved(10, 20) == (100.0, 100.0, 9.5, 4.5)
    assert Camera(100.0, 90.0, 3.0, 4.0).resolved(10, 20) == (100.0, 90.0, 3.0, 4.0)
