"""The Eigen test split (697 frames of KITTI raw): its list file, its files, its ground truth.

Ground truth is the raw velodyne scan projected into the camera (:func:`velodyne_to_depth`,
the monodepth convention) or, with ``gt="annotated"``, the KITTI depth completion annotated
map of the same frame (652 of the 697 frames have one). See ``docs/evaluation.md``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from .data import ENV_ROOTS, IndexReport, require_dir, rgb_path
from .errors import DataError, InputError
from .io import read_kitti_depth, read_text_lines
from .projection import project_points, projection_matrix, read_scan_depth, velodyne_to_depth

__all__ = ["EigenFrame", "EigenItem", "index_eigen", "project_points", "projection_matrix", "read_eigen_gt",
           "read_eigen_list", "velodyne_to_depth"]


@dataclass(frozen=True)
class EigenFrame:
    """One line of the Eigen test list: ``2011_09_26/2011_09_26_drive_0002_sync 0000000069 l``."""

    date: str
    drive: str
    frame: str
    camera: int  # 2 (left, ``l``) or 3 (right, ``r``)

    @property
    def name(self) -> str:
        return f"{self.drive}_{self.frame}_image_0{self.camera}"


_EIGEN_LINE = re.compile(r"^(\d{4}_\d{2}_\d{2})/(\S+_sync) (\d+) ([lr])$")


def read_eigen_list(path: Path) -> list[EigenFrame]:
    """Parse an Eigen split list file.

    Raises:
        DataError: missing file, or a line not of the form ``<date>/<drive> <frame> l|r``.
    """
    try:
        lines = read_text_lines(path)
    except InputError as exc:
        raise DataError(f"{exc}; pass the Eigen test list with --split-file") from None
    frames = []
    for number, line in enumerate(lines, 1):
        match = _EIGEN_LINE.match(line)
        if not match:
            raise DataError(f"{path}:{number}: '{line}' is not '<date>/<date>_drive_<id>_sync <frame> l|r'")
        date, drive, frame, side = match.groups()
        frames.append(EigenFrame(date, drive, f"{int(frame):010d}", 2 if side == "l" else 3))
    if not frames:
        raise DataError(f"{path}: empty split list")
    return frames


@dataclass(frozen=True)
class EigenItem:
    """Files of one Eigen test frame; ground truth from ``velodyne`` (a .bin) or ``annotated`` (a PNG)."""

    frame: EigenFrame
    rgb: Path
    velodyne: Path | None
    annotated: Path | None


def index_eigen(frames: Iterable[EigenFrame], raw_root: Path, gt: str = "velodyne",
                kitti_root: Path | None = None) -> tuple[list[EigenItem], IndexReport]:
    """Find the files of an Eigen split. ``gt='annotated'`` keeps frames with annotated ground truth (652 of 697).

    Raises:
        DataError: a root is missing, or no frame has all its files.
    """
    raw_root = require_dir(raw_root, "KITTI raw root", "--kitti-raw-root", ENV_ROOTS["kitti_raw_root"])
    if gt == "annotated":
        kitti_root = require_dir(kitti_root, "KITTI depth completion root (annotated ground truth)",
                                  "--kitti-root", ENV_ROOTS["kitti_root"])
    report = IndexReport(f"eigen ({gt} ground truth)", raw_root)
    items = []
    for frame in frames:
        drive_dir = raw_root / frame.date / frame.drive
        camera = f"image_0{frame.camera}"
        rgb = rgb_path(drive_dir / camera / "data", frame.frame)
        if rgb is None:
            report.drop("without RGB", drive_dir / camera / "data" / f"{frame.frame}.png")
            continue
        if gt == "annotated":
            candidates = [kitti_root / "data_depth_annotated" / split / frame.drive / "proj_depth" / "groundtruth"
                          / camera / f"{frame.frame}.png" for split in ("train", "val")]
            found = next((c for c in candidates if c.is_file()), None)
            if found is None:
                report.drop("without annotated ground truth", kitti_root / "data_depth_annotated" / "{train,val}"
                            / frame.drive / "proj_depth" / "groundtruth" / camera / f"{frame.frame}.png")
                continue
            items.append(EigenItem(frame, rgb, None, found))
        else:
            velodyne = drive_dir / "velodyne_points" / "data" / f"{frame.frame}.bin"
            if not velodyne.is_file():
                report.drop("without velodyne scan", velodyne)
                continue
            items.append(EigenItem(frame, rgb, velodyne, None))
    report.usable = len(items)
    if not items:
        raise DataError(f"{report.summary()}: no usable frame; check --kitti-raw-root (and --kitti-root for "
                        "--gt annotated)")
    return items, report


def read_eigen_gt(item: EigenItem, raw_root: Path) -> np.ndarray:
    """Ground truth of an Eigen frame, ``H x W float32`` metres (0 = none).

    Raises:
        DataError: unreadable scan / calibration / PNG.
    """
    if item.annotated is not None:
        try:
            return read_kitti_depth(item.annotated)
        except InputError as exc:
            raise DataError(str(exc)) from None
    return read_scan_depth(item.velodyne, raw_root / item.frame.date, item.frame.camera, item.rgb)
