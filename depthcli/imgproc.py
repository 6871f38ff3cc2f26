"""Image filters and resizing on numpy arrays (OpenCV): the classical completion baselines and
the canonical-camera resize of :mod:`depthcli.intrinsics`.

Besides ``io`` (files), this is the one module that calls OpenCV: the rest of the package sees
plain ``H x W x 3 uint8`` RGB and ``H x W float32`` metres.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np


@functools.lru_cache(maxsize=None)
def kernel(shape: str, size: int) -> np.ndarray:
    """``size x size uint8`` structuring element: ``full`` (all ones) or ``diamond`` (L1 ball)."""
    if shape == "full":
        return np.ones((size, size), np.uint8)
    if shape == "diamond":
        offsets = np.abs(np.arange(size) - size // 2)
        return (offsets[:, None] + offsets[None, :] <= size // 2).astype(np.uint8)
    raise ValueError(f"unknown kernel shape {shape!r}; use 'full' or 'diamond'")


def dilate(image: np.ndarray, shape: str, size: int) -> np.ndarray:
    """Grey-value dilation (a max filter over the kernel) of a ``float32`` image."""
    return cv2.dilate(np.ascontiguousarray(image, np.float32), kernel(shape, size))


def morph_close(image: np.ndarray, size: int) -> np.ndarray:
    """Morphological closing (dilation, then erosion) with a full ``size x size`` kernel."""
    return cv2.morphologyEx(np.ascontiguousarray(image, np.float32), cv2.MORPH_CLOSE, kernel("full", size))


def median_blur_5(image: np.ndarray) -> np.ndarray:
    """5x5 median filter of a ``float32`` image (OpenCV supports float only up to 5x5)."""
    return cv2.medianBlur(np.ascontiguousarray(image, np.float32), 5)


def gaussian_blur_5(image: np.ndarray) -> np.ndarray:
    """5x5 Gaussian blur, sigma derived from the size as OpenCV does (sigma 1.1)."""
    return cv2.GaussianBlur(np.ascontiguousarray(image, np.float32), (5, 5), 0)


def resize_rgb(rgb: np.ndarray, scale: float) -> np.ndarray:
    """``H x W x 3 uint8`` resized by ``scale`` (area averaging when shrinking, bilinear otherwise)."""
    height, width = rgb.shape[:2]
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)


def resize_depth(depth_m: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A dense ``float32`` depth map resized bilinearly to ``shape`` (H, W)."""
    return cv2.resize(np.ascontiguousarray(depth_m, np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def resize_nearest(array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``H x W`` (any dtype, bool too) resized to ``shape`` (H, W) by nearest neighbour: no value is blended."""
    kind = array.dtype
    source = np.ascontiguousarray(array, np.uint8 if kind == bool else None)
    out = cv2.resize(source, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    return out.astype(bool) if kind == bool else out


def move_returns(sparse_m: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A sparse ``H x W`` depth map (0 = none) on a resized grid ``shape``: each return moves to the
    pixel its centre falls in, the nearest one winning where several land together."""
    height, width = sparse_m.shape
    rows, cols = np.nonzero(sparse_m > 0)
    depth = sparse_m[rows, cols]
    new_rows = np.clip(np.floor((rows + 0.5) * shape[0] / height), 0, shape[0] - 1).astype(np.int64)
    new_cols = np.clip(np.floor((cols + 0.5) * shape[1] / width), 0, shape[1] - 1).astype(np.int64)
    out = np.full(shape, np.inf, dtype=np.float64)
    np.minimum.at(out, (new_rows, new_cols), depth)
    return np.where(np.isfinite(out), out, 0).astype(sparse_m.dtype)


#: EXIF orientation (tag 0x0112) -> the numpy steps that show the image upright, as
#: ``PIL.ImageOps.exif_transpose`` does: 2 mirror, 3 rotate 180, 4 flip, 5 transpose,
#: 6 rotate 90 clockwise, 7 transverse, 8 rotate 90 counter-clockwise
_UPRIGHT = {
    2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
    5: lambda a: a.swapaxes(0, 1), 6: lambda a: np.rot90(a, -1), 7: lambda a: a.swapaxes(0, 1)[::-1, ::-1],
    8: lambda a: np.rot90(a, 1),
}


def upright(image: np.ndarray, orientation: int) -> np.ndarray:
    """``image`` (``H x W [x C]``) turned as its EXIF ``orientation`` says (1 or unknown: unchanged)."""
    turn = _UPRIGHT.get(orientation)
    return image if turn is None else np.ascontiguousarray(turn(image))
