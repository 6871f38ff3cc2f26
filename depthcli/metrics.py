"""Depth metrics of the two benchmark protocols, on numpy arrays (docs/evaluation.md).

* Monocular estimation (Eigen protocol): per image over pixels with ``1e-3 < gt < 80`` m, the
  prediction clamped to ``[1e-3, 80]`` m, then averaged over images.
* Depth completion (KITTI devkit): per image over pixels with ``gt > 0``, then averaged; the
  leaderboard reports MAE / RMSE in millimetres, iMAE / iRMSE in 1/km, SILog x 100 and
  abs rel / sq rel in percent (the devkit binary prints the raw fractions).

All depth arrays are ``H x W float`` metres, 0 = no ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EIGEN_MIN_DEPTH_M = 1e-3
EIGEN_MAX_DEPTH_M = 80.0
DELTA_BASE = 1.25
MM_PER_M = 1000.0
M_PER_KM = 1000.0  # 1/m -> 1/km: multiply by 1000
PERCENT = 100.0  # the leaderboard's scale of SILog, abs rel and sq rel

#: Garg et al. crop as fractions of (H, W): rows [top, bottom), cols [left, right).
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
#: Eigen et al. crop as fractions of (H, W).
EIGEN_CROP = (0.3324324, 0.91351351, 0.0359477, 0.96405229)
CROPS = {"garg": GARG_CROP, "eigen": EIGEN_CROP, "none": None}

ESTIMATION_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")
COMPLETION_METRICS = ("rmse_mm", "mae_mm", "irmse_per_km", "imae_per_km",
                      "log_mae", "log_rmse", "silog_x100", "abs_rel_pct", "sq_rel_pct")


def crop_mask(shape: tuple[int, int], crop: str) -> np.ndarray:
    """``H x W bool`` mask of the evaluation crop (``garg``, ``eigen`` or ``none``).

    Fractions are multiplied by H / W and truncated to integers, as in the monodepth code
    (rows 153:371, cols 44:1197 at 375 x 1242 for ``garg``).
    """
    if crop not in CROPS:
        raise ValueError(f"unknown crop '{crop}'; use one of {', '.join(CROPS)}")
    height, width = shape
    mask = np.zeros((height, width), dtype=bool)
    fractions = CROPS[crop]
    if fractions is None:
        mask[:] = True
        return mask
    top, bottom, left, right = fractions
    mask[int(top * height):int(bottom * height), int(left * width):int(right * width)] = True
    return mask


@dataclass(frozen=True)
class EstimationProtocol:
    """How monocular depth is scored: which ground truth, which pixels, which crop.

    Attributes:
        name: ``eigen`` or ``eigen_benchmark``.
        gt_source: ``velodyne`` (raw scan projected to the image) or ``annotated`` (KITTI's
            accumulated depth PNGs).
        crop: default crop (``garg``, ``eigen`` or ``none``).
        gt_range_m: ground truth is scored where ``low < gt < high``.
        description: one line for the printed report.
    """

    name: str
    gt_source: str
    crop: str
    gt_range_m: tuple[float, float]
    description: str


#: The Eigen split as the monodepth family scores it (``eigen``), and monodepth2's
#: ``eigen_benchmark`` on KITTI's annotated depth: every pixel with ``gt > 0``, no crop and no
#: cap on the ground truth. Both clamp predictions to ``[1e-3, 80]`` m.
ESTIMATION_PROTOCOLS = {
    "eigen": EstimationProtocol("eigen", "velodyne", "garg", (EIGEN_MIN_DEPTH_M, EIGEN_MAX_DEPTH_M),
                                "Eigen split: 1e-3 < gt < 80 m, predictions clamped to [1e-3, 80] m"),
    "eigen_benchmark": EstimationProtocol("eigen_benchmark", "annotated", "none", (0.0, math.inf),
                                          "monodepth2 eigen_benchmark: annotated gt > 0, no crop, no gt cap, "
                                          "predictions clamped to [1e-3, 80] m"),
}


def estimation_metrics(gt_m: np.ndarray, pred_m: np.ndarray, mask: np.ndarray | None = None,
                       median_scaling: bool = False,
                       gt_range_m: tuple[float, float] = (EIGEN_MIN_DEPTH_M, EIGEN_MAX_DEPTH_M)
                       ) -> dict[str, float] | None:
    """The 7 Eigen-protocol metrics of one image (raw fractions and metres, as papers print them).

    Args:
        gt_m, pred_m: ``H x W`` metres (same shape).
        mask: extra ``H x W bool`` pixels to consider (the crop).
        median_scaling: multiply the prediction by ``median(gt) / median(pred)`` over the valid
            pixels (for relative-depth models; off for this metric model).
        gt_range_m: ground truth is valid where ``low < gt < high`` (``(1e-3, 80)`` for the
            Eigen split; ``(0, inf)`` for ``eigen_benchmark``).

    Returns:
        metric name -> value, or None when the image has no valid pixel.
    """
    gt_m = np.asarray(gt_m, dtype=np.float64)
    pred_m = np.asarray(pred_m, dtype=np.float64)
    valid = (gt_m > gt_range_m[0]) & (gt_m < gt_range_m[1])
    if mask is not None:
        valid &= mask
    if not valid.any():
        return None
    gt, pred = gt_m[valid], pred_m[valid]
    if median_scaling:
        pred = pred * (np.median(gt) / np.median(pred))
    pred = np.clip(pred, EIGEN_MIN_DEPTH_M, EIGEN_MAX_DEPTH_M)
    ratio = np.maximum(gt / pred, pred / gt)
    err = gt - pred
    return {
        "abs_rel": float(np.mean(np.abs(err) / gt)),
        "sq_rel": float(np.mean(err**2 / gt)),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "delta1": float(np.mean(ratio < DELTA_BASE)),
        "delta2": float(np.mean(ratio < DELTA_BASE**2)),
        "delta3": float(np.mean(ratio < DELTA_BASE**3)),
    }


def interpolate_background(pred_m: np.ndarray) -> np.ndarray:
    """Fill the pixels a prediction leaves empty exactly as the KITTI devkit does before scoring.

    The devkit's ``DepthImage::interpolateBackground`` (``io_depth.h``), vectorised. Empty means
    ``<= 0`` or not finite. In each row, a gap between two valid pixels takes the smaller of its
    two neighbours; pixels left of the first valid pixel copy it, pixels right of the last one
    copy that. Then, per column, pixels above the first filled row copy it and pixels below the
    last filled row copy that. Row ``[3, 0, 0, 0, 7]`` becomes ``[3, 3, 3, 3, 7]``.

    An empty row *between* filled rows is left at the devkit's invalid value (-1) there, and
    scored as -1 m; here it copies the filled row above, the only case where the two differ
    (model outputs are dense and never have one). An all-empty prediction stays all zero.

    Args:
        pred_m: ``H x W`` metres.

    Returns:
        ``H x W float64`` metres.
    """
    pred = np.asarray(pred_m, dtype=np.float64)
    valid = np.isfinite(pred) & (pred > 0)
    if valid.all() or not valid.any():
        return np.where(valid, pred, 0.0)
    height, width = pred.shape
    columns = np.broadcast_to(np.arange(width), (height, width))
    left = np.maximum.accumulate(np.where(valid, columns, -1), axis=1)  # last valid column at or before u
    right = np.minimum.accumulate(np.where(valid, columns, width)[:, ::-1], axis=1)[:, ::-1]  # first at or after
    rows = np.arange(height)[:, None]
    left_value = pred[rows, np.clip(left, 0, width - 1)]
    right_value = pred[rows, np.clip(right, 0, width - 1)]
    has_left, has_right = left >= 0, right < width
    out = np.where(valid, pred, 0.0)
    out = np.where(~valid & has_left & has_right, np.minimum(left_value, right_value), out)
    out = np.where(~valid & ~has_left & has_right, right_value, out)  # extrapolate to the left
    out = np.where(~valid & has_left & ~has_right, left_value, out)  # extrapolate to the right
    filled_rows = np.flatnonzero(valid.any(axis=1))  # every one of them is now fully filled
    source = np.maximum.accumulate(np.where(valid.any(axis=1), np.arange(height), -1))  # filled row at or above
    source = np.where(source < 0, filled_rows[0], source)  # above the first filled row: copy it
    return out[source]


def completion_metrics(gt_m: np.ndarray, pred_m: np.ndarray) -> dict[str, float] | None:
    """The KITTI devkit's depth-completion metrics of one image.

    Pixels with ``gt > 0`` are scored; empty prediction pixels are first filled with
    :func:`interpolate_background`, as the devkit does. Units are the leaderboard's (the devkit
    binary prints raw fractions): RMSE / MAE in mm, iRMSE / iMAE in 1/km, SILog as
    ``100 * sqrt(mean(d^2) - mean(d)^2)`` with ``d = log gt - log p``, abs rel and
    ``sq rel = mean((gt - p)^2 / gt^2)`` (the devkit's definition, not the Eigen one) in
    percent; log MAE / log RMSE on natural logs of metres, unscaled.

    Returns:
        metric name -> value, or None when the image has no ground truth pixel.
    """
    gt_m = np.asarray(gt_m, dtype=np.float64)
    pred_m = interpolate_background(pred_m)
    valid = gt_m > 0
    if not valid.any():
        return None
    gt, pred = gt_m[valid], pred_m[valid]
    # an all-zero prediction would give infinite inverse/log errors: floor it like the clamp above
    pred = np.maximum(pred, EIGEN_MIN_DEPTH_M)
    err = gt - pred
    inv_err = 1.0 / gt - 1.0 / pred
    log_err = np.log(gt) - np.log(pred)
    return {
        "rmse_mm": float(np.sqrt(np.mean(err**2)) * MM_PER_M),
        "mae_mm": float(np.mean(np.abs(err)) * MM_PER_M),
        "irmse_per_km": float(np.sqrt(np.mean(inv_err**2)) * M_PER_KM),
        "imae_per_km": float(np.mean(np.abs(inv_err)) * M_PER_KM),
        "log_mae": float(np.mean(np.abs(log_err))),
        "log_rmse": float(np.sqrt(np.mean(log_err**2))),
        "silog_x100": float(np.sqrt(max(np.mean(log_err**2) - np.mean(log_err) ** 2, 0.0)) * PERCENT),
        "abs_rel_pct": float(np.mean(np.abs(err) / gt) * PERCENT),
        "sq_rel_pct": float(np.mean(err**2 / gt**2) * PERCENT),
    }


class MetricAverager:
    """Mean of per-image metric dicts (images without valid pixels are counted, not averaged)."""

    def __init__(self, names: tuple[str, ...]):
        self.names = names
        self.sums = dict.fromkeys(names, 0.0)
        self.count = 0
        self.skipped = 0

    def add(self, metrics: dict[str, float] | None) -> None:
        if metrics is None:
            self.skipped += 1
            return
        for name in self.names:
            self.sums[name] += metrics[name]
        self.count += 1

    def result(self) -> dict[str, float]:
        """name -> mean over images (NaN when no image was scored)."""
        return {name: (self.sums[name] / self.count if self.count else float("nan")) for name in self.names}
