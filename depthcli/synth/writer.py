"""Output paths, exactly as the published KITTI and Virtual KITTI 2 trees name them.

The trees are listed in ``docs/synthetic-data.md`` (KITTI depth completion, KITTI raw, Virtual
KITTI 2); ``tests/test_synth.py`` reads every file back with the loaders of real data.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Optional

import numpy as np

from .. import io
from ..atomic import atomic_write
from ..weights import sha256_file

TMP_DIR = ".synth_tmp"  #: dense depth of pass 1 for pass 2 (removed at the end of a run)
PREVIEW_MAX_WIDTH = 800  #: wider previews are halved
SYNTH_DATE = "2000_01_01"  #: recording "date" of the synthetic KITTI-style drives (not a real KITTI date)
CAMERA = "image_02"
VKITTI_CAMERA = "Camera_0"


def drive_name(index: int) -> str:
    """``2000_01_01_drive_0001_sync`` for scene index 0."""
    return f"{SYNTH_DATE}_drive_{index + 1:04d}_sync"


def frame_name(frame: int) -> str:
    """KITTI's 10-digit zero-padded frame name."""
    return f"{frame:010d}"


def vkitti_scene_name(index: int) -> str:
    """``Scene01`` for scene index 0."""
    return f"Scene{index + 1:02d}"


class KittiPaths:
    """Paths of one KITTI-style drive under ``out/kitti`` and ``out/kitti_raw``."""

    def __init__(self, out: Path, index: int, split: str):
        self.out, self.drive, self.split = Path(out), drive_name(index), split
        self.kitti = self.out / "kitti"
        self.raw_date = self.out / "kitti_raw" / SYNTH_DATE

    def raw_image(self, frame: int) -> Path:
        return self.raw_date / self.drive / CAMERA / "data" / f"{frame_name(frame)}.png"

    def velodyne_bin(self, frame: int) -> Path:
        return self.raw_date / self.drive / "velodyne_points" / "data" / f"{frame_name(frame)}.bin"

    def velodyne_raw(self, frame: int) -> Path:
        return (self.kitti / "data_depth_velodyne" / self.split / self.drive / "proj_depth" / "velodyne_raw" / CAMERA
                / f"{frame_name(frame)}.png")

    def groundtruth(self, frame: int) -> Path:
        return (self.kitti / "data_depth_annotated" / self.split / self.drive / "proj_depth" / "groundtruth" / CAMERA
                / f"{frame_name(frame)}.png")

    def selection(self, kind: str, frame: int, suffix: str = ".png") -> Path:
        """val_selection_cropped file; ``kind`` is image, velodyne_raw, groundtruth_depth or intrinsics."""
        token = "image" if kind == "intrinsics" else kind
        name = f"{self.drive}_{token}_{frame_name(frame)}_{CAMERA}{suffix}"
        return self.kitti / "depth_selection" / "val_selection_cropped" / kind / name

    def calib_files(self) -> tuple:
        return self.raw_date / "calib_cam_to_cam.txt", self.raw_date / "calib_velo_to_cam.txt"


class VkittiPaths:
    """Paths of one Virtual KITTI 2 scene under ``out/vkitti``."""

    def __init__(self, out: Path, index: int):
        self.root = Path(out) / "vkitti" / vkitti_scene_name(index)

    def rgb(self, variation: str, frame: int) -> Path:
        return self.root / variation / "frames" / "rgb" / VKITTI_CAMERA / f"rgb_{frame:05d}.jpg"

    def depth(self, variation: str, frame: int) -> Path:
        return self.root / variation / "frames" / "depth" / VKITTI_CAMERA / f"depth_{frame:05d}.png"

    def intrinsic(self, variation: str) -> Path:
        return self.root / variation / "intrinsic.txt"

    def extrinsic(self, variation: str) -> Path:
        return self.root / variation / "extrinsic.txt"


def tree_sha256(out: Path, names: tuple[str, ...] = ("kitti", "kitti_raw", "vkitti")) -> str:
    """One sha256 over every file of the written layouts (path and contents, in path order).

    Names the tree for model cards and reports: ``stats.json`` itself records wall time, so its
    own hash differs between two runs that wrote the same frames.
    """
    digest = hashlib.sha256()
    for name in names:
        root = out / name
        if not root.is_dir():
            continue
        for path in sorted(p for p in root.rglob("*") if p.is_file()):
            digest.update(path.relative_to(out).as_posix().encode() + b"\0")
            digest.update(sha256_file(path).encode() + b"\n")
    return digest.hexdigest()


def write(path: Path, data: bytes) -> None:
    """Atomic write that creates parent folders and replaces an existing file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, data, overwrite=True)


def vkitti_intrinsic_text(n_frames: int, K: np.ndarray) -> str:
    """Virtual KITTI 2 ``intrinsic.txt``: header and one ``frame cameraID fx fy cx cy`` line per frame."""
    lines = ["frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]"]
    lines += [f"{f} 0 {K[0, 0]:.6f} {K[1, 1]:.6f} {K[0, 2]:.6f} {K[1, 2]:.6f}" for f in range(n_frames)]
    return "\n".join(lines) + "\n"


def vkitti_extrinsic_text(world_to_cam: list) -> str:
    """Virtual KITTI 2 ``extrinsic.txt``: one row-major 4 x 4 world -> camera matrix per frame."""
    lines = ["frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1"]
    for f, m in enumerate(world_to_cam):
        lines.append(f"{f} 0 " + " ".join(f"{v:.6f}" for v in np.asarray(m).ravel()))
    return "\n".join(lines) + "\n"


def intrinsics_text(K: np.ndarray) -> str:
    """val_selection_cropped ``intrinsics/*.txt``: 9 floats, row-major 3 x 3."""
    return " ".join(f"{v:.6e}" for v in np.asarray(K, dtype=np.float64).ravel()) + "\n"


def lidar_overlay(rgb: np.ndarray, sparse: np.ndarray) -> np.ndarray:
    """The LiDAR returns coloured by depth over a darkened ``rgb``, each drawn 2 px wide so it survives downscaling."""
    colours = io.colorize_depth(sparse)
    grown, grown_c = sparse.copy(), colours.copy()
    for dr, dc in ((0, 1), (1, 0), (1, 1)):
        shifted = np.roll(np.roll(sparse, dr, axis=0), dc, axis=1)
        fill = (grown == 0) & (shifted > 0)
        grown[fill] = shifted[fill]
        grown_c[fill] = np.roll(np.roll(colours, dr, axis=0), dc, axis=1)[fill]
    overlay = (rgb * 0.45).astype(np.uint8)
    overlay[grown > 0] = grown_c[grown > 0]
    return overlay


def write_preview(settings, path: Path) -> Optional[Path]:
    """``path`` <- one frame as a picture: RGB, LiDAR points over the RGB, dense depth (stacked).

    ``settings``: the run's ``pipeline.Settings``. Uses the first KITTI-style frame with ground truth (or the
    first vKITTI frame).
    """
    out, camera = Path(settings.out), settings.camera
    if settings.layout in ("kitti", "both"):
        index = settings.n_scenes - 1
        frame = list(settings.gt_frames())[0]
        paths = KittiPaths(out, index, settings.split(index))
        rgb = io.read_rgb(paths.raw_image(frame))
        sparse = io.read_kitti_depth(paths.velodyne_raw(frame))
        dense = io.read_npy_depth(out / TMP_DIR / paths.drive / f"{frame:010d}.npy")
    else:
        paths = VkittiPaths(out, 0)
        rgb = io.read_rgb(paths.rgb(settings.variations[0], 0))
        dense = io.read_vkitti_depth(paths.depth(settings.variations[0], 0))
        sparse = None
    panels = [rgb]
    if sparse is not None:
        panels.append(lidar_overlay(rgb, sparse))
    panels.append(io.colorize_depth(dense))
    picture = np.concatenate(panels, axis=0).astype(np.float32)
    if camera.width > PREVIEW_MAX_WIDTH:  # 2 x 2 box downscale keeps the picture small enough for a README
        hh, ww = picture.shape[0] // 2 * 2, picture.shape[1] // 2 * 2
        picture = picture[:hh, :ww].reshape(hh // 2, 2, ww // 2, 2, 3).mean(axis=(1, 3))
    write(path, io.encode_rgb_png(np.clip(picture + 0.5, 0, 255).astype(np.uint8), compression=9))
    return path
