"""Dataset loaders on tiny trees in each published layout; eq. 2 masking; Eigen projection.

The ``make_*`` builders are also used by test_train.py and test_metrics.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthcli import data
from depthcli.errors import DataError
from depthcli.io import atomic_write, encode_vkitti_depth, write_kitti_depth, write_rgb

HEIGHT, WIDTH = 48, 96  # tiny frames; training tests crop 32 x 64
DATE = "2011_09_26"


def scene(seed: int, height: int = HEIGHT, width: int = WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """A learnable toy scene: depth grows towards the horizon, RGB brightness follows depth."""
    rng = np.random.default_rng(seed)
    rows = np.arange(height, dtype=np.float32)[:, None]
    depth_m = 5.0 + 60.0 * (1.0 - rows / height) ** 2 + np.zeros((1, width), np.float32)
    depth_m = depth_m * (1.0 + 0.1 * rng.random())
    gray = np.clip(255.0 * (1.0 - depth_m / 80.0), 0, 255)
    rgb = np.repeat(gray[:, :, None], 3, axis=2).astype(np.uint8)
    rgb[:, :, 0] = rng.integers(0, 40, size=(height, width), dtype=np.uint8)
    return rgb, depth_m.astype(np.float32)


def lidar_mask(height: int = HEIGHT, width: int = WIDTH, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mask = np.zeros((height, width), bool)
    mask[height // 3::3] = rng.random((len(range(height // 3, height, 3)), width)) < 0.5
    return mask


def drive_name(index: int) -> str:
    return f"{DATE}_drive_{index:04d}_sync"


def make_kitti(root: Path, raw_root: Path, split: str = "train", drives=(1,), frames=(5, 6, 7),
               missing_rgb: int = 0) -> None:
    """KITTI depth completion + raw RGB; the last ``missing_rgb`` frames of each drive lack RGB."""
    for d in drives:
        drive = drive_name(d)
        for n, frame in enumerate(frames):
            rgb, depth_m = scene(d * 100 + frame)
            name = f"{frame:010d}.png"
            gt = np.where(np.arange(HEIGHT)[:, None] > HEIGHT // 4, depth_m, 0.0)
            sparse = np.where(lidar_mask(seed=frame), depth_m, 0.0)
            for sub, array in (("data_depth_annotated", gt), ("data_depth_velodyne", sparse)):
                kind = "groundtruth" if sub == "data_depth_annotated" else "velodyne_raw"
                folder = root / sub / split / drive / "proj_depth" / kind / "image_02"
                folder.mkdir(parents=True, exist_ok=True)
                write_kitti_depth(folder / name, array)
            if n < len(frames) - missing_rgb:
                rgb_dir = raw_root / DATE / drive / "image_02" / "data"
                rgb_dir.mkdir(parents=True, exist_ok=True)
                write_rgb(rgb_dir / name, rgb)


def make_val_selection(root: Path, count: int = 2) -> None:
    base = root / "depth_selection" / "val_selection_cropped"
    for i in range(count):
        rgb, depth_m = scene(500 + i)
        tag = f"{drive_name(23)}_{{}}_{215 + i:010d}_image_03"
        for sub in ("image", "velodyne_raw", "groundtruth_depth", "intrinsics"):
            (base / sub).mkdir(parents=True, exist_ok=True)
        write_rgb(base / "image" / (tag.format("image") + ".png"), rgb)
        write_kitti_depth(base / "velodyne_raw" / (tag.format("velodyne_raw") + ".png"),
                          np.where(lidar_mask(seed=i), depth_m, 0.0))
        write_kitti_depth(base / "groundtruth_depth" / (tag.format("groundtruth_depth") + ".png"), depth_m)
        (base / "intrinsics" / (tag.format("image") + ".txt")).write_text("721.5 0 600 0 721.5 170 0 0 1\n")


def _write_vkitti_depth(path: Path, depth_m: np.ndarray, sky: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, encode_vkitti_depth(depth_m, sky), overwrite=True)


def make_vkitti1(root: Path, frames: int = 3) -> None:
    for world in ("0001",):
        for variation in ("clone", "fog"):
            for f in range(frames):
                rgb, depth_m = scene(1000 + f)
                sky = np.zeros_like(depth_m, bool)
                sky[:4] = True
                rgb_path = root / data.VKITTI1_RGB / world / variation / f"{f:05d}.png"
                rgb_path.parent.mkdir(parents=True, exist_ok=True)
                write_rgb(rgb_path, rgb)
                _write_vkitti_depth(root / data.VKITTI1_DEPTH / world / variation / f"{f:05d}.png", depth_m, sky)


def make_vkitti2(root: Path, frames: int = 3, missing_depth: int = 0) -> None:
    for scene_name in ("Scene01",):
        for variation in ("clone",):
            for camera in ("Camera_0", "Camera_1"):
                base = root / scene_name / variation / "frames"
                for f in range(frames):
                    rgb, depth_m = scene(2000 + f)
                    sky = np.zeros_like(depth_m, bool)
                    sky[:4] = True
                    rgb_path = base / "rgb" / camera / f"rgb_{f:05d}.jpg"
                    rgb_path.parent.mkdir(parents=True, exist_ok=True)
                    write_rgb(rgb_path, rgb)
                    if f < frames - missing_depth:
                        _write_vkitti_depth(base / "depth" / camera / f"depth_{f:05d}.png", depth_m, sky)


# calibration for the Eigen tests: velodyne (x fwd, y left, z up) -> camera (right, down, fwd) =
# (-y, -z, x), no translation, R_rect = I: pixel u = fx * -y / x + cx, v = fx * -z / x + cy
FX, CX, CY = 50.0, 40.0, 20.0


def make_eigen(raw_root: Path, frames=((1, 5),)) -> Path:
    date_dir = raw_root / DATE
    date_dir.mkdir(parents=True, exist_ok=True)
    p_rect = f"{FX} 0 {CX} 0 0 {FX} {CY} 0 0 0 1 0"
    (date_dir / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        f"S_rect_02: {WIDTH}.0 {HEIGHT}.0\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: {p_rect}\nP_rect_03: {p_rect}\n")
    (date_dir / "calib_velo_to_cam.txt").write_text("calib_time: x\nR: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
    lines = []
    for d, frame in frames:
        drive = drive_name(d)
        velo_dir = date_dir / drive / "velodyne_points" / "data"
        velo_dir.mkdir(parents=True, exist_ok=True)
        points = eigen_points()
        (velo_dir / f"{frame:010d}.bin").write_bytes(points.astype(np.float32).tobytes())
        rgb_dir = date_dir / drive / "image_02" / "data"
        rgb_dir.mkdir(parents=True, exist_ok=True)
        write_rgb(rgb_dir / f"{frame:010d}.png", scene(frame)[0])
        lines.append(f"{DATE}/{drive} {frame:010d} l")
    split = raw_root / "eigen_test_files.txt"
    split.write_text("\n".join(lines) + "\n")
    return split


def eigen_points() -> np.ndarray:
    """Hand-made points: (x, y, z, r). Expected pixels (row, col) -> depth in test_projection."""
    return np.array([
        [10.0, 0.0, 0.0, 1],      # u = 40, v = 20 -> pixel (row 19, col 39), depth 10
        [20.0, 4.0, 2.0, 1],      # u = 30, v = 15 -> pixel (14, 29), depth 20
        [5.0, 1.0, 0.5, 1],       # u = 30, v = 15 -> same pixel, nearer: wins with depth 5
        [-10.0, 0.0, 0.0, 1],     # behind the car: dropped
        [10.0, -100.0, 0.0, 1],   # u = 540: outside the image
        [8.0, 6.3, 0.0, 1],       # u = 0.625 -> round 1, minus 1 = 0: pixel (19, 0), depth 8
        [10.0, 7.9, 0.0, 1],      # u = 0.5 -> round 0, minus 1 = -1: outside
    ], dtype=np.float32)


# ----------------------------------------------------------------------------- tests


def test_kitti_completion_layout_and_missing_partners(tmp_path):
    make_kitti(tmp_path / "kitti", tmp_path / "raw", frames=(5, 6, 7), missing_rgb=1)
    samples, report = data.index_kitti_completion(tmp_path / "kitti", tmp_path / "raw", "train")
    assert len(samples) == 2 and report.usable == 2
    assert report.missing == {"without KITTI raw RGB": 1}
    assert "0000000007.png" in report.summary()
    frame = data.read_frame(samples[0], 80.0)
    assert frame.rgb.shape == (HEIGHT, WIDTH, 3) and frame.sparse_m.shape == (HEIGHT, WIDTH)
    assert frame.dense_valid.sum() == (frame.dense_m > 0).sum() > 0
    assert not frame.dense_valid[0].any()  # annotated ground truth is empty at the top


def test_missing_roots_are_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("DEPTHMT_KITTI_ROOT", raising=False)
    with pytest.raises(DataError, match="--kitti-root"):
        data.index_kitti_completion(None, tmp_path, "train")
    with pytest.raises(DataError, match="velodyne_raw/image_02"):
        data.index_kitti_completion(tmp_path, tmp_path, "train")
    with pytest.raises(DataError, match="vkitti_1.3.1_rgb"):
        data.index_vkitti(tmp_path)


def test_roots_precedence(tmp_path, monkeypatch):
    config = tmp_path / "roots.json"
    config.write_text('{"kitti_root": "/from/file", "vkitti_root": "/v/file"}')
    monkeypatch.setenv("DEPTHMT_KITTI_ROOT", "/from/env")
    monkeypatch.setenv("DEPTHMT_KITTI_RAW_ROOT", "/raw/env")
    roots = data.resolve_roots(vkitti_root="/v/option", config_file=config)
    assert roots == data.DataRoots(Path("/from/file"), Path("/raw/env"), Path("/v/option"))


def test_val_selection_cropped(tmp_path):
    make_val_selection(tmp_path, count=2)
    samples, report = data.index_val_selection(tmp_path)
    assert len(samples) == 2 and not report.missing
    assert "_groundtruth_depth_" in samples[0].dense.name and "_velodyne_raw_" in samples[0].sparse.name


@pytest.mark.parametrize("version", ["1.3.1", "2"])
def test_vkitti_layouts_and_sky(tmp_path, version):
    if version == "1.3.1":
        make_vkitti1(tmp_path, frames=2)
        expected, name = 4, "vkitti 1.3.1"
    else:
        make_vkitti2(tmp_path, frames=3, missing_depth=1)
        expected, name = 4, "vkitti 2"
    samples, report = data.index_vkitti(tmp_path)
    assert len(samples) == expected and report.name == name
    if version == "2":
        assert report.missing == {"without depth": 2}
    frame = data.read_frame(samples[0], 80.0)
    assert frame.sky[:4].all() and not frame.sky[4:].any()
    assert np.all(frame.dense_m[:4] == 80.0) and frame.dense_valid.all()  # sky: far and valid
    assert frame.dense_m.max() <= 80.0


def test_eq2_synthetic_sparse_keeps_depth_only_where_the_real_scan_has_returns():
    dense = np.arange(12, dtype=np.float32).reshape(3, 4) + 1
    mask = np.zeros((3, 4), bool)
    mask[1, 1] = mask[2, 3] = mask[0, 0] = True
    sky = np.zeros((3, 4), bool)
    sky[0] = True
    sparse = data.synthetic_sparse(dense, mask, sky)
    expected = np.zeros((3, 4), np.float32)
    expected[1, 1], expected[2, 3] = dense[1, 1], dense[2, 3]  # (0, 0) is sky: no LiDAR return
    np.testing.assert_array_equal(sparse, expected)


def test_draw_training_sample_is_deterministic_and_uses_real_masks(tmp_path):
    make_kitti(tmp_path / "kitti", tmp_path / "raw")
    make_vkitti2(tmp_path / "vk", frames=2)
    real, _ = data.index_kitti_completion(tmp_path / "kitti", tmp_path / "raw", "train")
    synthetic, _ = data.index_vkitti(tmp_path / "vk")
    sources = data.TrainSources(tuple(real), tuple(synthetic), tuple(s.sparse for s in real))
    seen = set()
    for index in range(12):
        a = data.draw_training_sample(sources, index, 0, (32, 64), 0.5, 80.0)
        b = data.draw_training_sample(sources, index, 0, (32, 64), 0.5, 80.0)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
        assert a["rgb"].shape == (32, 64, 3) and a["sparse_m"].shape == (32, 64)
        seen.add(bool(a["synthetic"]))
        if a["synthetic"]:
            on = a["sparse_m"] > 0
            np.testing.assert_array_equal(a["sparse_m"][on], a["dense_m"][on])
            assert 0 < on.mean() < 0.5
    assert seen == {True, False}
    with pytest.raises(DataError, match="smaller than"):
        data.draw_training_sample(sources, 0, 0, (64, 128), 0.5, 80.0)


def test_simulated_scan_mask_density_and_empty_top():
    mask = data.simulated_scan_mask((375, 1242), np.random.default_rng(0))
    assert 0.03 < mask.mean() < 0.07
    assert not mask[:100].any()


def test_velodyne_projection_known_pixels(tmp_path):
    split = make_eigen(tmp_path / "raw")
    frames = data.read_eigen_list(split)
    assert frames == [data.EigenFrame(DATE, drive_name(1), "0000000005", 2)]
    items, report = data.index_eigen(frames, tmp_path / "raw")
    depth = data.read_eigen_gt(items[0], tmp_path / "raw")
    expected = np.zeros((HEIGHT, WIDTH), np.float32)
    expected[19, 39], expected[14, 29], expected[19, 0] = 10.0, 5.0, 8.0
    np.testing.assert_array_equal(depth, expected)


def test_eigen_list_errors_and_annotated_variant(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26/2011_09_26_drive_0002_sync 69\n")
    with pytest.raises(DataError, match="bad.txt:1"):
        data.read_eigen_list(bad)
    split = make_eigen(tmp_path / "raw", frames=((1, 5), (1, 6)))
    make_kitti(tmp_path / "kitti", tmp_path / "raw2", frames=(5,))  # annotated gt only for frame 5
    items, report = data.index_eigen(data.read_eigen_list(split), tmp_path / "raw", "annotated", tmp_path / "kitti")
    assert [i.frame.frame for i in items] == ["0000000005"]
    assert report.missing == {"without annotated ground truth": 1}
