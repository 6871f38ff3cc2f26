"""Builders shared by the test modules: tiny images, LiDAR PNGs and dataset trees in each layout.

Test modules import these from here, never from one another.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np

from depthcli import data
from depthcli.atomic import atomic_write
from depthcli.io import encode_vkitti_depth, write_kitti_depth, write_rgb

def write_rgb_png(path: Path, height: int, width: int, seed: int = 0) -> np.ndarray:
    rgb = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), rgb[:, :, ::-1])
    return rgb


def write_sparse_png(path: Path, height: int, width: int, seed: int = 0, density: float = 0.05) -> np.ndarray:
    rng = np.random.default_rng(seed)
    value = (rng.uniform(2, 60, (height, width)) * 256).astype(np.uint16)
    value[rng.uniform(size=(height, width)) > density] = 0
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), value)
    return value.astype(np.float32) / 256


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


def make_raw_drive(raw_root: Path, frames=((1, 5),), wall_m: float = 20.0) -> None:
    """A KITTI raw tree whose camera is KITTI's own (fx 721.5377, principal point row 172.854,
    1242 x 375): velodyne (x fwd, y left, z up) -> camera (-y, -z, x), no translation. Each scan
    is a grid of points on a wall ``wall_m`` ahead, so its projection has many returns."""
    from depthcli.sensors import KITTI_CX, KITTI_CY, KITTI_FX, KITTI_HEIGHT, KITTI_WIDTH

    date_dir = raw_root / DATE
    date_dir.mkdir(parents=True, exist_ok=True)
    p_rect = f"{KITTI_FX} 0 {KITTI_CX} 0 0 {KITTI_FX} {KITTI_CY} 0 0 0 1 0"
    (date_dir / "calib_cam_to_cam.txt").write_text(
        f"S_rect_02: {KITTI_WIDTH}.0 {KITTI_HEIGHT}.0\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: {p_rect}\n"
        f"P_rect_03: {p_rect}\n")
    (date_dir / "calib_velo_to_cam.txt").write_text("calib_time: x\nR: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
    y, z = np.meshgrid(np.linspace(-12, 12, 200), np.linspace(-2.5, 3.0, 40))
    points = np.stack([np.full(y.size, wall_m), y.ravel(), z.ravel(), np.ones(y.size)], axis=1).astype(np.float32)
    for d, frame in frames:
        drive = date_dir / drive_name(d)
        (drive / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
        (drive / "velodyne_points" / "data" / f"{frame:010d}.bin").write_bytes(points.tobytes())
        (drive / "image_02" / "data").mkdir(parents=True, exist_ok=True)
        write_rgb(drive / "image_02" / "data" / f"{frame:010d}.png", scene(frame, KITTI_HEIGHT, KITTI_WIDTH)[0])


def load_benchmark(script: Path):
    """A ``benchmarks/`` script (not a package module) imported as a module, for its functions."""
    spec = importlib.util.spec_from_file_location(script.stem, script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
