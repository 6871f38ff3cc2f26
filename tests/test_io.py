"""I/O round trips, conversions and refusals (the formats of the README's "Formats" section)."""

from __future__ import annotations

import os


import cv2
import numpy as np
import pytest
from PIL import Image

from depthcli import io
from depthcli.atomic import atomic_write
from depthcli.errors import InputError


def test_kitti_depth_round_trip_is_exact_on_the_256_grid(tmp_path):
    depth_m = np.arange(0, 65536, dtype=np.float32).reshape(256, 256) / 256.0
    path = tmp_path / "d.png"
    assert io.write_kitti_depth(path, depth_m)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.ndim == 2
    np.testing.assert_array_equal(io.read_kitti_depth(path), depth_m)


def test_kitti_encoding_rounds_clips_and_invalidates():
    depth_m = np.array([[0.0, 1.0 / 512 + 1e-6, 10.0, 300.0], [np.nan, np.inf, -5.0, 255.99]], dtype=np.float32)
    raw = cv2.imdecode(np.frombuffer(io.encode_kitti_depth(depth_m), np.uint8), cv2.IMREAD_UNCHANGED)
    assert raw.tolist() == [[0, 1, 2560, 65535], [0, 65535, 0, round(255.99 * 256)]]


def test_vkitti_depth_is_centimetres_and_sky_is_invalid(tmp_path):
    raw = np.array([[100, 65535], [2550, 0]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "v.png"), raw)
    np.testing.assert_allclose(io.read_vkitti_depth(tmp_path / "v.png"), [[1.0, 0.0], [25.5, 0.0]])
    np.testing.assert_allclose(io.read_vkitti_depth(tmp_path / "v.png", sky_m=80.0)[0, 1], 80.0)
    # a sky pixel written in KITTI encoding must not become 655 m
    depth_m = io.read_vkitti_depth(tmp_path / "v.png")
    assert cv2.imdecode(np.frombuffer(io.encode_kitti_depth(depth_m), np.uint8), -1)[0, 1] == 0


@pytest.mark.parametrize("image, found", [
    (np.full((4, 5), 7, np.uint8), "8-bit"),
    (np.full((4, 5, 3), 7, np.uint16), "3-channel"),
    (np.full((4, 5, 3), 7, np.uint8), "3-channel"),
])
def test_depth_reader_refuses_8bit_and_colour(tmp_path, image, found):
    path = tmp_path / "bad.png"
    cv2.imwrite(str(path), image)
    with pytest.raises(InputError, match=found) as info:
        io.read_kitti_depth(path)
    assert str(path) in str(info.value) and "16-bit" in str(info.value)


def test_depth_reader_warns_on_8bit_values_in_16bit(tmp_path):
    path = tmp_path / "looks8.png"
    cv2.imwrite(str(path), np.full((4, 5), 200, np.uint16))
    with pytest.warns(io.DepthFormatWarning, match="8-bit"):
        io.read_kitti_depth(path)


def test_rgb_reader_converts_every_layout(tmp_path):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "c.png"), rgb[:, :, ::-1])
    np.testing.assert_array_equal(io.read_rgb(tmp_path / "c.png"), rgb)

    gray = rgb[:, :, 0]
    cv2.imwrite(str(tmp_path / "g.png"), gray)
    np.testing.assert_array_equal(io.read_rgb(tmp_path / "g.png"), np.repeat(gray[:, :, None], 3, 2))

    rgba = np.concatenate([rgb, np.full((6, 7, 1), 9, np.uint8)], axis=2)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    np.testing.assert_array_equal(io.read_rgb(tmp_path / "a.png"), rgb)

    rgb16 = rgb.astype(np.uint16) * 257
    cv2.imwrite(str(tmp_path / "c16.png"), rgb16[:, :, ::-1])
    np.testing.assert_array_equal(io.read_rgb(tmp_path / "c16.png"), rgb)

    for ext in (".bmp", ".tif"):
        cv2.imwrite(str(tmp_path / f"c{ext}"), rgb[:, :, ::-1])
        np.testing.assert_array_equal(io.read_rgb(tmp_path / f"c{ext}"), rgb)
    cv2.imwrite(str(tmp_path / "c.jpg"), rgb[:, :, ::-1])
    assert io.read_rgb(tmp_path / "c.jpg").shape == (6, 7, 3)


def test_pil_conversion():
    rgb = np.random.default_rng(2).integers(0, 256, (5, 4, 3), dtype=np.uint8)
    np.testing.assert_array_equal(io.rgb_from_pil(Image.fromarray(rgb)), rgb)
    assert io.rgb_from_pil(Image.fromarray(rgb[:, :, 0], "L")).shape == (5, 4, 3)


@pytest.mark.parametrize("name, data, message", [
    ("empty.png", b"", "empty file"),
    ("random.png", bytes(np.random.default_rng(0).integers(0, 256, 500, dtype=np.uint8)), "not a readable image"),
    ("text.jpg", b"this is not a jpeg\n" * 20, "not a readable image"),
])
def test_unreadable_files_are_refused_with_their_name(tmp_path, name, data, message):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(InputError, match=message) as info:
        io.read_rgb(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_truncated_images_are_refused(tmp_path, ext):
    rgb = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    full = tmp_path / f"full{ext}"
    cv2.imwrite(str(full), rgb)
    cut = tmp_path / f"cut{ext}"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(InputError, match="truncated"):
        io.read_rgb(cut)


def test_missing_file():
    with pytest.raises(InputError, match="not found"):
        io.read_rgb("/nonexistent/x.png")


def test_npy_and_color_outputs(tmp_path):
    depth_m = np.linspace(0.5, 90, 20 * 30, dtype=np.float32).reshape(20, 30)
    io.write_npy(tmp_path / "d.npy", depth_m)
    loaded = np.load(tmp_path / "d.npy", allow_pickle=False)
    assert loaded.dtype == np.float32
    np.testing.assert_array_equal(loaded, depth_m)
    io.write_color(tmp_path / "d.png", depth_m)
    color = io.read_rgb(tmp_path / "d.png")
    assert color.shape == (20, 30, 3)
    assert not np.array_equal(color[0, 0], color[-1, -1])  # near and far differ


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_written_files_get_the_mode_open_would_give(tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic_write(tmp_path / "a.bin", b"x")
        atomic_write(tmp_path / "b.bin", b"x", overwrite=True)
        (tmp_path / "plain.bin").write_bytes(b"x")
    finally:
        os.umask(old)
    expected = (tmp_path / "plain.bin").stat().st_mode & 0o777
    assert expected == 0o666 & ~umask
    assert {(tmp_path / name).stat().st_mode & 0o777 for name in ("a.bin", "b.bin")} == {expected}


def test_atomic_write_never_clobbers_unless_asked(tmp_path):
    path = tmp_path / "out.bin"
    assert atomic_write(path, b"first")
    assert not atomic_write(path, b"second")
    assert path.read_bytes() == b"first"
    assert atomic_write(path, b"third", overwrite=True)
    assert path.read_bytes() == b"third"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]  # no temporary files left
