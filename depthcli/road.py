"""The camera's height above the road: the networks' depths scaled to it, and capped by the road.

The networks learned KITTI's camera, 1.65 m above the road, and read distance mostly from where
a row lies below the horizon: a camera ``h`` metres high sees the road on each row at ``h / 1.65``
times KITTI's depth there. :func:`at_height` scales their answer by that (the identity at
KITTI's height). On the synthetic test seen from 2.0 m and 1.3 m (docs/evaluation.md
§ "The road ceiling") Abs Rel 0.212 -> 0.181 and 0.298 -> 0.212, with the ceiling below.

The road ceiling: below the horizon, nothing the camera sees lies beyond the road.

A pinhole camera ``h`` metres above a flat road, looking level, sees the road on image row ``v``
(below the principal point's row ``cy``) at depth ``fy * h / (v - cy)``. Anything on that pixel
stands on or above the road, so its depth is at most that: a car's lower half, a hedge or a kerb
is nearer than the road behind it. :func:`road_ceiling` caps an estimate there, ``ROAD_MARGIN``
above the flat road's depth, because real roads slope and cars pitch: on the 11 realval frames
13 % of the velodyne returns below the horizon lie more than 1.1 x beyond the flat road (p99
1.38 x), and on the synthetic test 26 % (its roads have hills).

Measured with small-snap (docs/evaluation.md § "The road ceiling"): realval Abs Rel 0.284 ->
0.263, the synthetic other-camera test (fx given) 0.292 -> 0.108, the synthetic KITTI-camera test
0.144 -> 0.150. Rows at or above the horizon are left as they are.

numpy only: the last steps of :meth:`depthcli.inference.DepthPredictor.estimate`.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import InputError
from .sensors import CAMERA_HEIGHT_M

#: the cap, as a multiple of the flat road's depth (1.0: 0.263 on realval, 1.05: 0.261, 1.1: 0.263,
#: 1.2: 0.272; the synthetic KITTI-camera test 0.169, 0.156, 0.150, 0.145)
ROAD_MARGIN = 1.1
#: heights accepted for a car's camera above the road, metres (KITTI's: 1.65; a bumper to a truck roof)
CAMERA_HEIGHT_RANGE_M = (0.2, 5.0)


def check_camera_height(metres: float, option: str = "--camera-height") -> float:
    """``metres`` if it is a height a car's camera could have (:data:`CAMERA_HEIGHT_RANGE_M`).

    Raises:
        InputError: naming ``option``, the value, the range and the way out.
    """
    low, high = CAMERA_HEIGHT_RANGE_M
    if isinstance(metres, bool) or not isinstance(metres, numbers.Real) or not (math.isfinite(metres) and low <= metres <= high):
        raise InputError(f"{option} {metres!r}: expected the camera's height above the road, {low:g}-{high:g} m "
                         "(KITTI's: 1.65)")
    return float(metres)


def at_height(depth: np.ndarray, camera_height_m: float, max_depth_m: float) -> np.ndarray:
    """The networks' ``depth`` (metres, for KITTI's 1.65 m camera) for a camera ``camera_height_m`` high,
    at most ``max_depth_m``."""
    if camera_height_m == CAMERA_HEIGHT_M:
        return depth
    return np.minimum(depth * (camera_height_m / CAMERA_HEIGHT_M), max_depth_m).astype(depth.dtype, copy=False)


def road_depth(height: int, fy: float, cy: float, camera_height_m: float) -> np.ndarray:
    """Depth of a flat road per image row, ``(height,)`` float64 metres; ``inf`` at and above the horizon.

    Args:
        height: image rows. fy: focal length in pixels (rows). cy: the principal point's row.
        camera_height_m: the camera's height above the road.
    """
    below = np.arange(height, dtype=np.float64) - cy
    with np.errstate(divide="ignore"):
        return np.where(below > 0, fy * camera_height_m / np.where(below > 0, below, 1.0), np.inf)


def road_ceiling(depth: np.ndarray, fy: float, cy: float, camera_height_m: float,
                 margin: float = ROAD_MARGIN) -> np.ndarray:
    """``depth`` (``H x W`` metres) capped at ``margin`` x the flat road's depth of each row below the horizon."""
    cap = margin * road_depth(depth.shape[0], fy, cy, camera_height_m)
    return np.minimum(depth, cap[:, None]).astype(depth.dtype, copy=False)


#: :func:`ground_height`: the road is sought in the image's lowest ``GROUND_ROWS`` and middle ``GROUND_COLS`` (fractions)
GROUND_ROWS = 0.3
GROUND_COLS = 0.6
GROUND_MIN_POINTS = 40


def ground_height(depth: np.ndarray, fx: float, cx: float, cy: float, fy: float | None = None) -> float | None:
    """The camera's height above the road (metres), fitted to the depth map's road points; None if unsure.

    ``depth`` is a z-depth map (metres, 0 = none), dense or as sparse as a LiDAR scan. Its pixels
    in the bottom-centre of the image are lifted into the camera frame (x right, y down) and a
    plane ``y = a x + b z + c`` is fitted to them by least squares, three times, each time on the
    points within a tighter band (0.5, 0.2, 0.08 m) of the last fit, starting from the lowest level
    that holds a fifth as many points as the fullest one (:func:`_lowest_level`), so cars, trucks
    and kerbs fall away. The answer is the camera's distance to that plane. None when fewer than
    ``GROUND_MIN_POINTS`` points stay or the plane is tilted more than ~11 degrees (no road there).
    """
    fy = fx if fy is None else fy
    h, w = depth.shape
    top, left, right = int(h * (1 - GROUND_ROWS)), int(w * (1 - GROUND_COLS) / 2), int(w * (1 + GROUND_COLS) / 2)
    window = depth[top:, left:right].astype(np.float64)
    rows, cols = np.nonzero(window > 0)
    z = window[rows, cols]
    x = (cols + left - cx) * z / fx
    y = (rows + top - cy) * z / fy
    plane = _lowest_level(y)
    for band in (0.5, 0.2, 0.08):
        if plane is None:
            return None
        keep = np.abs(y - (plane[0] * x + plane[1] * z + plane[2])) < band
        if keep.sum() < GROUND_MIN_POINTS:
            return None
        design = np.stack([x[keep], z[keep], np.ones(int(keep.sum()))], axis=1)
        plane = np.linalg.lstsq(design, y[keep], rcond=None)[0]
    a, b, c = plane
    if np.hypot(a, b) > 0.2:
        return None
    return float(c / np.sqrt(1 + a * a + b * b))


def _lowest_level(y: np.ndarray) -> np.ndarray | None:
    """A level plane ``(0, 0, c)`` at the lowest 10 cm band of heights ``y`` (metres below the camera, from 0.3 m)
    that holds at least a fifth of the fullest band's points and ``GROUND_MIN_POINTS``: the road, not a
    truck's bumper in front of it; None if no band does."""
    counts, edges = np.histogram(y, bins=np.arange(0.3, 5.0, 0.1))
    full = np.nonzero((counts >= GROUND_MIN_POINTS) & (counts >= 0.2 * counts.max(initial=0)))[0]
    if not len(full):
        return None
    low = full[-1]
    return np.array([0.0, 0.0, float((edges[low] + edges[low + 1]) / 2)])
