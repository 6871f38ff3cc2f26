"""Classical depth completion: the reference fills every learned completion is compared with.

Each fill takes ``H x W`` sparse metres (0 = no return) and returns ``H x W float32`` metres,
dense wherever the input has at least one return (all zero only if the input is).

* ``nearest``: every pixel takes the depth of the nearest return (exact Euclidean pixel
  distance).
* ``linear``: linear interpolation on the Delaunay triangulation of the returns, nearest
  return outside their convex hull: the "linear interpolation" row of depth-completion papers.
* ``rowcol``: separable linear interpolation, along each row between that row's returns, then
  along each column; nearest for what is left. The strongest classical fill when whole scan
  lines are present (e.g. a random half of a scan's points).
* ``ipbasic``: Ku, Harakeh and Waslander, "In Defense of Classical Image Processing: Fast
  Depth Completion on the CPU" (CRV 2018), its fast variant with Gaussian blur, written from
  the paper's description.

They need scipy (``pip install 'depthmt[baselines]'``): its exact Euclidean distance transform
and Delaunay triangulation. (OpenCV's labelled distance transform is a 5x5 chamfer
approximation: on a 16-beam KITTI scan it gives 5 % of the pixels a return up to 3.7 px
farther than the nearest one.)
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import InputError
from .imgproc import dilate, gaussian_blur_5, median_blur_5, morph_close

SCIPY_MISSING = "the classical baselines need scipy: pip install 'depthmt[baselines]'"

#: IP-Basic inverts depth as ``max - d`` so that dilation (a max filter) prefers near returns.
IPBASIC_INVERSION_M = 100.0
#: below this (metres, inverted or not) IP-Basic treats a pixel as empty
IPBASIC_EMPTY_M = 0.1


def _valid(sparse_m: np.ndarray) -> np.ndarray:
    return np.isfinite(sparse_m) & (sparse_m > 0)


def nearest_fill(sparse_m: np.ndarray) -> np.ndarray:
    """Nearest-return fill: ``H x W`` sparse metres -> dense ``float32`` metres.

    Raises:
        InputError: scipy is not installed.
    """
    try:
        from scipy.ndimage import distance_transform_edt
    except ImportError:
        raise InputError(SCIPY_MISSING) from None
    sparse = np.asarray(sparse_m, dtype=np.float32)
    valid = _valid(sparse)
    if valid.all() or not valid.any():
        return np.where(valid, sparse, 0.0).astype(np.float32)
    rows, cols = distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return sparse[rows, cols]


def rowcol_fill(sparse_m: np.ndarray) -> np.ndarray:
    """Separable linear interpolation: rows, then columns, then nearest for the rest.

    The row / column passes are :func:`depthcli.fills.rowcol_fill`, the same function the
    fill-input DG computes on its input.
    """
    import torch

    from .fills import rowcol_fill as rowcol_tensor

    sparse = np.where(_valid(sparse_m), sparse_m, 0.0).astype(np.float32)
    with torch.no_grad():
        both = rowcol_tensor(torch.from_numpy(sparse)[None, None])[0, 0].numpy()
    return nearest_fill(both)


def linear_fill(sparse_m: np.ndarray) -> np.ndarray:
    """Delaunay-triangulated linear interpolation of the returns; nearest return outside the hull.

    Pixel centres are the integer (row, col) coordinates. Fewer than 3 returns, or returns on
    one line (no triangle), fall back to the nearest fill.

    Raises:
        InputError: scipy is not installed.
    """
    try:
        from scipy.interpolate import LinearNDInterpolator
        from scipy.spatial import QhullError
    except ImportError:
        raise InputError(SCIPY_MISSING) from None
    sparse = np.asarray(sparse_m, dtype=np.float32)
    nearest = nearest_fill(sparse)
    rows, cols = np.nonzero(_valid(sparse))
    if len(rows) < 3:
        return nearest
    try:
        interpolate = LinearNDInterpolator(np.column_stack([rows, cols]).astype(np.float64),
                                           sparse[rows, cols].astype(np.float64))
    except QhullError:
        return nearest
    grid_r, grid_c = np.mgrid[0:sparse.shape[0], 0:sparse.shape[1]]
    inside = interpolate(grid_r, grid_c)
    return np.where(np.isfinite(inside), inside, nearest).astype(np.float32)


def ipbasic_fill(sparse_m: np.ndarray) -> np.ndarray:
    """IP-Basic, fast variant: invert, diamond dilation, closing, hole fill, extend up, blur, invert.

    Steps (Ku et al. 2018, section III): depth is inverted (``100 - d``) so morphological
    max filters keep the nearer surface; a 5x5 diamond dilation grows each return; a 5x5
    closing joins neighbouring returns; empty pixels take a 7x7 dilation; each column's top
    value is extended to the top of the image and what is still empty takes a 31x31 dilation;
    a 5x5 median blur removes outliers, a 5x5 Gaussian blur (of the valid pixels) smooths;
    depth is inverted back. Pixels still empty take the nearest filled value.
    """
    sparse = np.asarray(sparse_m, dtype=np.float32)
    valid = _valid(sparse) & (sparse > IPBASIC_EMPTY_M)
    if not valid.any():
        return np.zeros_like(sparse)
    inverted = np.where(valid, IPBASIC_INVERSION_M - sparse, 0.0).astype(np.float32)
    depth = dilate(inverted, "diamond", 5)
    depth = morph_close(depth, 5)
    empty = depth < IPBASIC_EMPTY_M
    depth[empty] = dilate(depth, "full", 7)[empty]
    # extend the highest value of each column to the top of the image
    filled = depth > IPBASIC_EMPTY_M
    top = np.argmax(filled, axis=0)
    columns = np.arange(depth.shape[1])
    top_values = depth[top, columns]
    above = (np.arange(depth.shape[0])[:, None] < top[None, :]) & filled.any(axis=0)[None, :]
    depth = np.where(above, top_values[None, :], depth)
    empty = depth < IPBASIC_EMPTY_M
    depth[empty] = dilate(depth, "full", 31)[empty]
    depth = median_blur_5(depth)
    filled = depth > IPBASIC_EMPTY_M
    depth = np.where(filled, gaussian_blur_5(depth), depth)
    filled = depth > IPBASIC_EMPTY_M
    out = np.where(filled, IPBASIC_INVERSION_M - depth, 0.0).astype(np.float32)
    return nearest_fill(out)


BASELINES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "nearest": nearest_fill,
    "linear": linear_fill,
    "rowcol": rowcol_fill,
    "ipbasic": ipbasic_fill,
}
