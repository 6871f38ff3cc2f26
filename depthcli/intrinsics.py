"""Other cameras: read a focal length and map images to the training camera's focal length.

The model learned KITTI's colour camera (fx = 721.5 px): from it, an object's size in pixels
says how far away it is. A camera with another focal length shows the same object at another
size, so its depth would come out scaled by ``KITTI_FX / fx``. As in Metric3D's canonical
camera, the image is resized by ``KITTI_FX / fx`` before the network sees it (so it looks as
if taken with KITTI's focal length) and the depth map is resized back: depth values need no
rescaling. The camera's height above the road is :mod:`depthcli.road`'s (a scale of the depths
and the road ceiling); its pitch is not corrected.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .io import read_calib_file, read_text_lines
from .pointcloud import Camera
from .sensors import KITTI_FX

#: the scale is refused outside this range: the resized image would be a few pixels or huge
MIN_SCALE, MAX_SCALE = 0.05, 8.0


def read_focal_length(path: str | os.PathLike) -> float:
    """fx in pixels from an intrinsics file.

    Accepted: KITTI depth-selection ``intrinsics/*.txt`` (9 numbers, row-major 3 x 3 K), a
    KITTI raw ``calib_cam_to_cam.txt`` (``P_rect_02``) or a KITTI object ``calib/*.txt``
    (``P2``).

    Raises:
        InputError: unreadable file, or no focal length in it.
    """
    path = Path(path)
    lines = read_text_lines(path)
    if lines and ":" not in lines[0]:
        try:
            values = [float(v) for v in " ".join(lines).split()]
        except ValueError:
            values = []
        if len(values) == 9:
            return _check_fx(values[0], path)
    else:
        calib = read_calib_file(path)
        for key in ("P_rect_02", "P2"):
            if key in calib and calib[key].size == 12:
                return _check_fx(float(calib[key][0]), path)
    raise InputError(f"{path}: no focal length found; expected 9 numbers (a 3x3 K, as in KITTI's intrinsics/*.txt) "
                     "or a KITTI calibration file with P_rect_02 or P2")


def _check_fx(fx: float, where) -> float:
    """``fx`` if it is a usable focal length (positive, and a canonical scale within [0.05, 8])."""
    if not np.isfinite(fx) or fx <= 0:
        raise InputError(f"{where}: focal length {fx} is not a positive number of pixels")
    scale = KITTI_FX / fx
    if not MIN_SCALE <= scale <= MAX_SCALE:
        raise InputError(f"{where}: focal length {fx:g} px would resize the image by {scale:.3g}; expected a "
                         f"focal length between {KITTI_FX / MAX_SCALE:.0f} and {KITTI_FX / MIN_SCALE:.0f} px")
    return fx


def canonical_scale(fx: float | None) -> float:
    """Resize factor that gives an image of focal length ``fx`` KITTI's focal length (1.0 for None).

    Raises:
        InputError: ``fx`` is not positive, or the factor is outside [0.05, 8].
    """
    if fx is None:
        return 1.0
    return KITTI_FX / _check_fx(float(fx), "--fx")


def check_canonical_size(shape: tuple[int, ...], fx: float | None, max_pixels: int | None, name) -> None:
    """Refuse an image whose resize to KITTI's focal length (:func:`canonical_scale`) exceeds ``max_pixels``.

    The network runs on the resized image, so that size is what the pixel limit is about: a
    short focal length enlarges the image (fx 180 px: 4 x 4 as many pixels).

    Raises:
        InputError: naming ``name``, the sizes and the fix.
    """
    scale = canonical_scale(fx)
    height, width = shape[:2]
    resized = max(1, round(height * scale)) * max(1, round(width * scale))  # as imgproc.resize_rgb rounds
    if max_pixels is not None and resized > max_pixels:
        raise InputError(f"{name}: {width} x {height} resized by {scale:.3g} for fx {fx:g} px is {resized / 1e6:.1f} MP, "
                         f"more than the {max_pixels / 1e6:.1f} MP limit; downscale it or raise --max-pixels")


def read_camera(path: str | os.PathLike) -> Camera:
    """Focal lengths and principal point in pixels from an intrinsics file (formats as :func:`read_focal_length`).

    From a 3 x 3 K: ``fx = K[0,0]``, ``fy = K[1,1]``, ``(cx, cy) = (K[0,2], K[1,2])``; from a
    3 x 4 projection P (``P_rect_02`` / ``P2``) the same entries of P.

    Raises:
        InputError: unreadable file, no camera matrix in it, or a focal length that is not positive.
    """
    path = Path(path)
    lines = read_text_lines(path)
    values: list[float] = []
    if lines and ":" not in lines[0]:
        try:
            values = [float(v) for v in " ".join(lines).split()]
        except ValueError:
            values = []
        if len(values) != 9:
            values = []
    else:
        calib = read_calib_file(path)
        values = next((list(calib[key]) for key in ("P_rect_02", "P2") if key in calib and calib[key].size == 12), [])
    if not values:
        raise InputError(f"{path}: no focal length found; expected 9 numbers (a 3x3 K, as in KITTI's "
                         "intrinsics/*.txt) or a KITTI calibration file with P_rect_02 or P2")
    row = 3 if len(values) == 9 else 4  # K is 3 x 3, P is 3 x 4 (row-major)
    fx, fy = _check_fx(values[0], path), _check_fx(values[row + 1], path)
    return Camera(fx, fy, values[2], values[row + 2])
