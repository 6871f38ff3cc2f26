"""The Python API: ``estimate`` and ``complete`` for scripts.

    >>> from depthcli import estimate, complete
    >>> depth_m = estimate(rgb)            # rgb: H x W x 3 uint8, RGB order
    >>> dense_m = complete(sparse_m)       # sparse_m: H x W float32 metres, 0 = missing

Inputs can be numpy arrays, PIL images, paths, or lists of these; a list returns a list.
Outputs are ``H x W float32`` depth in metres, the size of the input.
"""

from __future__ import annotations

import threading

from .inference import DepthPredictor, load_model
from .inputs import as_arrays, as_rgb, as_sparse
from .road import check_camera_height
from .sensors import CAMERA_HEIGHT_M

__all__ = ["estimate", "complete", "load_model", "DepthPredictor", "as_rgb", "as_sparse"]

_CACHE: dict[tuple, DepthPredictor] = {}
_CACHE_LOCK = threading.Lock()


def _predictor(weights, device: str, precision: str) -> DepthPredictor:
    key = (str(weights) if weights is not None else None, str(device), precision)
    with _CACHE_LOCK:
        if key not in _CACHE:
            _CACHE[key] = load_model(weights, device=device, precision=precision)
        return _CACHE[key]


def estimate(inputs, *, weights=None, device: str = "auto", batch_size: int = 4, precision: str = "auto",
             fx=None, cy=None, camera_height=CAMERA_HEIGHT_M, road_ceiling=True):
    """Monocular metric depth from RGB: SG then DG, capped by the road below the horizon.

    Args:
        inputs: ``H x W x 3 uint8`` RGB array (or float in [0, 1]), a PIL image, an image path,
            or a list of these.
        weights: manifest name or checkpoint path; None = the manifest's default.
        device: ``auto``, ``cpu``, ``cuda`` or ``mps``.
        batch_size: images of equal size run together in batches of this many.
        precision: ``auto`` (default: bf16 where the CPU / GPU has it natively, else fp32),
            ``fp32``, ``bf16`` or ``fp16`` (GPU).
        fx: the camera's focal length in pixels, one for all inputs or a list (None: KITTI's
            721.5 px). The model learned KITTI's camera; images of another focal length are
            resized to it before the networks (see :mod:`depthcli.intrinsics`) and shown to them
            as KITTI's camera frames a scene (:mod:`depthcli.framing`). Without it, a camera of
            focal length f gets depths about ``721.5 / f`` times the truth.
        cy: with ``fx``, the principal point's row in pixels (one for all or a list; None: the
            image centre). It places the horizon of a level camera, which the framing uses.
        camera_height: the camera's height above the road in metres (KITTI's 1.65): the
            networks learned KITTI's, and their depths are scaled by ``camera_height / 1.65``.
        road_ceiling: below the horizon, cap the depth at 1.1 x where a flat road would be seen
            from that height (:mod:`depthcli.road`). False: no cap.

    Returns:
        ``H x W float32`` metres in (0, max_depth_m] (a list for a list input).

    Raises:
        InputError: an input is unreadable or has the wrong shape / values.
        WeightsError: the weights are missing or fail verification.
    """
    camera_height = check_camera_height(camera_height, "camera_height")  # before reading any input
    single, arrays = as_arrays(inputs, as_rgb)
    out = _predictor(weights, device, precision).estimate(arrays, batch_size, fx, cy, camera_height, road_ceiling)
    return out[0] if single else out


def complete(inputs, *, weights=None, device: str = "auto", batch_size: int = 4, precision: str = "auto",
             keep_input: bool = True, bracket: bool | None = None):
    """Dense depth from sparse LiDAR depth: DG alone (no RGB needed).

    Args:
        inputs: ``H x W float32`` metres with 0 = no measurement, a 16-bit PIL image or a
            KITTI depth PNG / ``.npy`` path (value / 256 = metres), or a list of these.
        weights, device, batch_size, precision: as for :func:`estimate`.
        keep_input: keep the measured depth at the input's returns (default); False gives
            DG's own output there too.
        bracket: the rows' own fills instead of DG's answer where they are surer
            (:func:`depthcli.fills.classical_fills`): between two returns of a row at most 32 px apart
            that agree within 10 %, their linear fill; on a random subset of a scan
            (:func:`depthcli.fills.thinned_rings`), also the mean of the row's returns within 4 px
            where they agree within 10 %; on depth denser than a scan, DG's learned per-pixel
            choice among that and six classical fills (weights with a fill choice, as the
            default; :class:`depthcli.models.FillChoice`), else the per-pixel median of that, a
            row/column linear fill and the nearest return. Better
            where the input is a random subset of denser depth, worse on raw LiDAR scans
            (docs/evaluation.md). None (default): on for each input whose returns do not lie
            as a raw scan's rings do (:func:`depthcli.fills.looks_like_scan`); True forces it.
            On a raw scan, unless False: DG's answer held between the scan lines above and
            below each pixel, and the column's line fill where they agree
            (:func:`depthcli.fills.column_bracket`). False: DG's answer as it is.

    Returns:
        ``H x W float32`` metres in (0, max_depth_m] (a list for a list input); near returns
        beyond max_depth_m, up to their fill.

    Raises:
        InputError: NaN / inf / negative values, wrong shape, 8-bit or colour "depth" files.
        WeightsError: the weights are missing or fail verification.
    """
    single, arrays = as_arrays(inputs, as_sparse)
    out = _predictor(weights, device, precision).complete(arrays, batch_size, keep_input, bracket)
    return out[0] if single else out
