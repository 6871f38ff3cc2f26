"""A KITTI raw velodyne scan as depth in a camera: the projection behind Eigen ground truth and
raw-drive training targets.

Leaf module (numpy and :mod:`depthcli.io` only), so both :mod:`depthcli.data` (training on raw
drives) and :mod:`depthcli.eigen` (the Eigen test split) use it without importing each other.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import DataError, InputError
from .io import read_calib_file, read_rgb, read_velodyne_points

CAM_TO_CAM, VELO_TO_CAM = "calib_cam_to_cam.txt", "calib_velo_to_cam.txt"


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


def read_scan_depth(velodyne: Path, date_dir: Path, camera: int, rgb: Path | None = None,
                    shape: tuple[int, int] | None = None) -> np.ndarray:
    """A raw drive's scan projected into ``image_0<camera>``: ``H x W float32`` metres, 0 = no return.

    Reads ``velodyne`` (``N x 4`` float32) and the date's ``calib_cam_to_cam.txt`` /
    ``calib_velo_to_cam.txt`` in ``date_dir``. The image size is ``shape``, else ``S_rect_0c``
    of the calibration, else the size of ``rgb``.

    Raises:
        DataError: an unreadable scan or calibration, a calibration without the entries the
            projection needs, or scan points that are not finite.
    """
    try:
        cam_to_cam = read_calib_file(date_dir / CAM_TO_CAM, required={"R_rect_00": 9, f"P_rect_0{camera}": 12})
        velo_to_cam = read_calib_file(date_dir / VELO_TO_CAM, required={"R": 9, "T": 3})
        points = read_velodyne_points(velodyne)  # refuses NaN / inf points
    except InputError as exc:
        raise DataError(str(exc)) from None
    if shape is None and f"S_rect_0{camera}" not in cam_to_cam:
        if rgb is None:
            raise DataError(f"{date_dir / CAM_TO_CAM}: no 'S_rect_0{camera}' image size and no image given")
        try:
            shape = read_rgb(rgb).shape[:2]
        except InputError as exc:
            raise DataError(str(exc)) from None
    return velodyne_to_depth(points, cam_to_cam, velo_to_cam, camera, shape)


def read_calib_camera(date_dir: Path, camera: int) -> tuple[float, float]:
    """``(fx, cy)`` in pixels of ``image_0<camera>``: ``P_rect_0c[0, 0]`` and ``P_rect_0c[1, 2]`` of the date's calibration.

    Raises:
        DataError: unreadable calibration or no usable ``P_rect_0c`` line.
    """
    try:
        calib = read_calib_file(date_dir / CAM_TO_CAM, required={f"P_rect_0{camera}": 12})
    except InputError as exc:
        raise DataError(str(exc)) from None
    values = calib[f"P_rect_0{camera}"]
    if values[0] <= 0:
        raise DataError(f"{date_dir / CAM_TO_CAM}: P_rect_0{camera} has fx {values[0]:g}; "
                        "use the calibration file of the KITTI raw drive's date")
    return float(values[0]), float(values[6])
