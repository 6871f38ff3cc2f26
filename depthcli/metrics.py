"""Depth metrics of the two benchmark protocols (SPEC section 6), on numpy arrays.

* Monocular estimation (Eigen protocol): per image over pixels with ``1e-3 < gt < 80`` m, the
  prediction clamped to ``[1e-3, 80]`` m, then averaged over images.
* Depth completion (KITTI devkit): per image over pixels with ``gt > 0``, then averaged; the
  devkit reports MAE / RMSE in millimetres and iMAE / iRMSE in 1/km.

All depth arrays are ``H x W float`` metres, 0 = no ground truth.
"""

from __future__ import annotations

import numpy as np

from .io import nearest_valid_index

EIGEN_MIN_DEPTH_M = 1e-3
EIGEN_MAX_DEPTH_M = 80.0
DELTA_BASE = 1.25
MM_PER_M = 1000.0
M_PER_KM = 1000.0  # 1/m -> 1/km: multiply by 1000

#: Garg et al. crop as fractions of (H, W): rows [top, bottom), cols [left, right).
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
#: Eigen et al. crop as fractions of (H, W).
EIGEN_CROP = (0.3324324, 0.91351351, 0.0359477, 0.96405229)
CROPS = {"garg": GARG_CROP, "eigen": EIGEN_CROP, "none": None}

ESTIMATION_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")
COMPLETION_METRICS = ("rmse_mm", "mae_mm", "irmse_per_km", "imae_per_km",
                      "log_mae", "log_rmse", "silog", "abs_rel", "sq_rel")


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


def estimation_metrics(gt_m: np.ndarray, pred_m: np.ndarray, mask: np.ndarray | None = None,
                       median_scaling: bool = False) -> dict[str, float] | None:
    """The 7 Eigen-protocol metrics of one image.

    Args:
        gt_m, pred_m: ``H x W`` metres (same shape).
        mask: extra ``H x W bool`` pixels to consider (the crop); validity ``1e-3 < gt < 80`` is
            always applied.
        median_scaling: multiply the prediction by ``median(gt) / median(pred)`` over the valid
            pixels (for relative-depth models; off for this metric model).

    Returns:
        metric name -> value, or None when the image has no valid pixel.
    """
    gt_m = np.asarray(gt_m, dtype=np.float64)
    pred_m = np.asarray(pred_m, dtype=np.float64)
    valid = (gt_m > EIGEN_MIN_DEPTH_M) & (gt_m < EIGEN_MAX_DEPTH_M)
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


def fill_zeros_nearest(pred_m: np.ndarray) -> np.ndarray:
    """Fill pixels a prediction leaves at 0 (or non-finite) from the nearest valid pixel.

    The devkit scores dense predictions; this makes a sparse or holed prediction dense. An
    all-zero prediction stays zero.
    """
    pred_m = np.asarray(pred_m, dtype=np.float64)
    valid = np.isfinite(pred_m) & (pred_m > 0)
    if valid.all() or not valid.any():
        return np.where(valid, pred_m, 0.0)
    rows, cols = nearest_valid_index(valid)
    return pred_m[rows, cols]


def completion_metrics(gt_m: np.ndarray, pred_m: np.ndarray) -> dict[str, float] | None:
    """The KITTI devkit's depth-completion metrics of one image.

    Pixels with ``gt > 0`` are scored; zero predictions are first filled from their neighbours.
    RMSE / MAE in mm, iRMSE / iMAE in 1/km; log metrics and SILog on natural logs of metres;
    ``sq_rel = mean((gt - p)^2 / gt^2)`` (the devkit's definition, not the Eigen one).

    Returns:
        metric name -> value, or None when the image has no ground truth pixel.
    """
    gt_m = np.asarray(gt_m, dtype=np.float64)
    pred_m = fill_zeros_nearest(pred_m)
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
        "silog": float(np.sqrt(max(np.mean(log_err**2) - np.mean(log_err) ** 2, 0.0))),
        "abs_rel": float(np.mean(np.abs(err) / gt)),
        "sq_rel": float(np.mean(err**2 / gt**2)),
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
