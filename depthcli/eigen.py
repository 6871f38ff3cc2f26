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
from .io import read_calib_file, read_kitti_depth, read_rgb, read_text_lines, read_velodyne_points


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


def projection_matrix(cam_to_cam: dict[str, np.ndarray], velo_to_cam: dict[str, np.ndarray],
                      camera: int) -> tuple[np.ndarray, tuple[int, int] | None]:
    """``P = P_rect_0c @ R_rect_00 @ [R|T]`` (``3 x 4``, velodyne -> image_0c pixels) and the
    image ``(H, W)`` from ``S_rect_0c`` (None when the calibration has no such entry)."""
    velo_to_cam_4 = np.eye(4)
    velo_to_cam_4[:3, :3] = velo_to_cam["R"].reshape(3, 3)
    velo_to_cam_4[:3, 3] = velo_to_cam["T"].reshape(3)
    rect = np.eye(4)
    rect[:3, :3] = cam_to_cam["R_rect_00"].reshape(3, 3)
    projection = cam_to_cam[f"P_rect_0{camera}"].reshape(3, 4) @ rect @ velo_to_cam_4
    size = cam_to_cam.get(f"S_rect_0{camera}")
    shape = (int(size[1]), int(size[0])) if size is not None else None
    return projection, shape


def velodyne_to_depth(points: np.ndarray, cam_to_cam: dict[str, np.ndarray], velo_to_cam: dict[str, np.ndarray],
                      camera: int, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Project a velodyne scan into camera ``camera`` (2 or 3): the Eigen-split ground truth.

    ``P = P_rect_0c @ R_rect_00 @ [R|T]`` (:func:`projection_matrix`), returns chosen by
    :func:`project_points`; depth = the velodyne forward coordinate x.

    Args:
        points: ``N x 4`` float32 (x, y, z, reflectance).
        shape: ``(H, W)``; default from ``S_rect_0c`` in the calibration.

    Returns:
        ``H x W float32`` metres, 0 where no point projects.
    """
    projection, default_shape = projection_matrix(cam_to_cam, velo_to_cam, camera)
    height, width = shape or default_shape
    pixel, depth, _ = project_points(points, projection, (height, width))
    out = np.zeros(height * width, dtype=np.float32)
    out[pixel] = depth
    return out.reshape(height, width)


def project_points(points: np.ndarray, projection: np.ndarray, shape: tuple[int, int]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The visible returns of a scan: nearest point per pixel, as the Eigen ground truth takes them.

    Points with x < 0 are dropped; pixel = round(u, v) - 1 (monodepth / MATLAB parity); points
    outside the image are dropped; where several points hit a pixel the nearest wins, chosen
    explicitly (sorted by pixel and depth), so the order of the points does not matter.

    Returns:
        ``(flat pixel index, depth = velodyne x in metres, row of the point in points)``.
    """
    height, width = shape
    pts = np.asarray(points, dtype=np.float64)[:, :4].copy()
    rows = np.flatnonzero(pts[:, 0] >= 0)
    pts = pts[rows]
    pts[:, 3] = 1.0
    image = pts @ projection.T
    with np.errstate(divide="ignore", invalid="ignore"):  # x == 0 points land at infinity: dropped below
        u = np.round(image[:, 0] / image[:, 2]) - 1
        v = np.round(image[:, 1] / image[:, 2]) - 1
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < width) & (v < height)
    pixel = v[inside].astype(np.int64) * width + u[inside].astype(np.int64)
    depth, rows = pts[inside, 0], rows[inside]
    order = np.lexsort((depth, pixel))
    keep = order[np.unique(pixel[order], return_index=True)[1]]
    return pixel[keep], depth[keep].astype(np.float32), rows[keep]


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
    try:
        if item.annotated is not None:
            return read_kitti_depth(item.annotated)
        date_dir = raw_root / item.frame.date
        cam_to_cam = read_calib_file(date_dir / "calib_cam_to_cam.txt")
        velo_to_cam = read_calib_file(date_dir / "calib_velo_to_cam.txt")
        points = read_velodyne_points(item.velodyne)
    except InputError as exc:
        raise DataError(str(exc)) from None
    for key in ("R_rect_00", f"P_rect_0{item.frame.camera}"):
        if key not in cam_to_cam:
            raise DataError(f"{date_dir / 'calib_cam_to_cam.txt'}: no '{key}' entry")
    for key in ("R", "T"):
        if key not in velo_to_cam:
            raise DataError(f"{date_dir / 'calib_velo_to_cam.txt'}: no '{key}' entry")
    shape = None if f"S_rect_0{item.frame.camera}" in cam_to_cam else read_rgb(item.rgb).shape[:2]
    return velodyne_to_depth(points, cam_to_cam, velo_to_cam, item.frame.camera, shape)
