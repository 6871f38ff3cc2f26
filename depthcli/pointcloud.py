"""Depth maps -> 3-D points in the camera frame (pure numpy; writing PLY files is :mod:`depthcli.io`'s).

Conventions (the pinhole model, as in KITTI's calibration):

* camera frame: **x right, y down, z forward** (along the optical axis), metres;
* pixel ``(u, v)`` = (column, row), with integer coordinates at pixel **centres**: the top-left
  pixel's centre is ``(0, 0)``;
* a depth map holds **z** (the distance along the optical axis, as KITTI's do), not the range
  along the ray, so ``x = (u - cx) * z / fx`` and ``y = (v - cy) * z / fy``;
* pixels whose depth is 0, negative or not finite are invalid and give no point; points come in
  row-major order of the valid pixels, so ``rgb[valid_pixels(depth_m)]`` are their colours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "depth_to_points", "point_colors", "valid_pixels"]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics in pixels; ``fy`` defaults to ``fx``, the principal point to the image centre.

    The image centre is ``((W - 1) / 2, (H - 1) / 2)`` with pixel centres at integer coordinates.
    """

    fx: float
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    def resolved(self, height: int, width: int) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` for an ``height x width`` image, defaults filled in."""
        return (float(self.fx), float(self.fx if self.fy is None else self.fy),
                (width - 1) / 2.0 if self.cx is None else float(self.cx),
                (height - 1) / 2.0 if self.cy is None else float(self.cy))


def valid_pixels(depth_m: np.ndarray) -> np.ndarray:
    """``H x W bool``: where ``depth_m`` is finite and positive (the pixels that become points)."""
    depth_m = np.asarray(depth_m)
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth_m) & (depth_m > 0)


def depth_to_points(depth_m: np.ndarray, fx: float, fy: float | None = None, cx: float | None = None,
                    cy: float | None = None) -> np.ndarray:
    """Back-project a depth map to points in the camera frame.

    Args:
        depth_m: ``H x W`` depth (z) in metres; 0, negative or non-finite = invalid.
        fx, fy: focal lengths in pixels (``fy`` defaults to ``fx``).
        cx, cy: principal point in pixels (defaults: the image centre, ``(W - 1) / 2``, ``(H - 1) / 2``).

    Returns:
        ``N x 3 float32`` (x right, y down, z forward; metres), one row per valid pixel in
        row-major order.

    Raises:
        ValueError: ``depth_m`` is not 2-D, or a focal length is not a positive finite number.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {depth_m.shape}")
    fx, fy, cx, cy = Camera(fx, fy, cx, cy).resolved(*depth_m.shape)
    for name, value in (("fx", fx), ("fy", fy)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} = {value} is not a positive number of pixels")
    height, width = depth_m.shape
    valid = valid_pixels(depth_m)
    z = depth_m[valid].astype(np.float32)
    # x / z and y / z of each column and row, indexed through broadcast views: no H x W temporaries
    x_per_z = ((np.arange(width) - cx) / fx).astype(np.float32)
    y_per_z = ((np.arange(height) - cy) / fy).astype(np.float32)
    points = np.empty((z.size, 3), np.float32)
    points[:, 0] = np.broadcast_to(x_per_z[None, :], (height, width))[valid] * z
    points[:, 1] = np.broadcast_to(y_per_z[:, None], (height, width))[valid] * z
    points[:, 2] = z
    return points


def point_colors(depth_m: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """``N x 3 uint8`` colours of :func:`depth_to_points`'s points, from an ``H x W x 3 uint8`` image.

    Raises:
        ValueError: the image is not ``H x W x 3`` of the depth map's size.
    """
    depth_m, rgb = np.asarray(depth_m), np.asarray(rgb)
    if rgb.shape != depth_m.shape + (3,):
        raise ValueError(f"colours must be {depth_m.shape + (3,)} to match the depth map, got {rgb.shape}")
    return np.ascontiguousarray(rgb[valid_pixels(depth_m)], dtype=np.uint8)
