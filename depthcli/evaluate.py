"""The two benchmark protocols: Eigen-split monocular estimation and KITTI devkit completion.

Each ``evaluate_*`` function takes a prediction function (numpy in, numpy out) so the same code
scores a trained model, a classical baseline or another tool's saved outputs. Results carry
the protocol (split, crop, caps, scaling) next to the numbers.

Baselines (classical, no learning; used as reference rows):

* completion ``nearest``: every pixel takes the depth of the nearest LiDAR return (L2 distance,
  via OpenCV's distance transform).
* completion ``linear``: separable linear interpolation: along each image row between the
  returns on that row (Velodyne scan lines are near-horizontal), then along each column between
  the rows filled so far; what is still empty (above the top scan line, beyond the outermost
  returns) takes the nearest filled value. No triangulation.
* estimation ``mean``: a constant depth everywhere (the train-set mean, ``--mean-depth``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import data as datasets
from .errors import DataError, InputError
from .io import read_kitti_depth, read_rgb
from .metrics import (COMPLETION_METRICS, ESTIMATION_METRICS, MetricAverager, completion_metrics,
                      crop_mask, estimation_metrics, fill_zeros_nearest)

EstimateFn = Callable[[Sequence[np.ndarray]], list[np.ndarray]]  # H x W x 3 uint8 -> H x W metres
CompleteFn = Callable[[Sequence[np.ndarray]], list[np.ndarray]]  # H x W metres (0 = none) -> metres
ProgressFn = Callable[[int, int], None]


@dataclass
class EvalResult:
    """Mean metrics, how many frames were scored / skipped, and the protocol used."""

    metrics: dict[str, float]
    frames: int
    skipped: int
    protocol: dict[str, object]
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"metrics": self.metrics, "frames": self.frames, "skipped": self.skipped,
                "protocol": self.protocol, "notes": self.notes}


# ----------------------------------------------------------------------------- baselines


def nearest_fill(sparse_m: np.ndarray) -> np.ndarray:
    """``H x W`` sparse metres (0 = none) -> dense metres by nearest-neighbour fill."""
    return fill_zeros_nearest(sparse_m).astype(np.float32)


def _interp_lines(values: np.ndarray) -> np.ndarray:
    """Linear interpolation along axis 1 between the non-zero entries of each line (rows of ``values``)."""
    out = values.copy()
    positions = np.arange(values.shape[1])
    for line, row in enumerate(values):
        known = np.flatnonzero(row > 0)
        if len(known) >= 2:
            span = slice(known[0], known[-1] + 1)
            out[line, span] = np.interp(positions[span], known, row[known])
    return out


def linear_fill(sparse_m: np.ndarray) -> np.ndarray:
    """Separable linear interpolation of a LiDAR scan: rows, then columns, then nearest for the rest.

    Args:
        sparse_m: ``H x W`` metres, 0 = no return.

    Returns:
        ``H x W float32`` metres (all zero only if the input is).
    """
    sparse = np.asarray(sparse_m, dtype=np.float64)
    rows_filled = _interp_lines(sparse)
    both = _interp_lines(rows_filled.T).T
    return fill_zeros_nearest(both).astype(np.float32)


BASELINES: dict[str, Callable[[np.ndarray], np.ndarray]] = {"nearest": nearest_fill, "linear": linear_fill}


def mean_depth_estimator(mean_depth_m: float) -> EstimateFn:
    """The 'train set mean' baseline: every pixel predicts ``mean_depth_m``."""
    return lambda rgbs: [np.full(rgb.shape[:2], mean_depth_m, dtype=np.float32) for rgb in rgbs]


# ----------------------------------------------------------------------------- estimation


def evaluate_estimation(estimate: EstimateFn, items: list[datasets.EigenItem], raw_root: Path,
                        crop: str = "garg", median_scaling: bool = False, gt_kind: str = "velodyne",
                        progress: ProgressFn | None = None) -> EvalResult:
    """Eigen-protocol metrics (SPEC section 6) over ``items``.

    Ground truth is the projected velodyne scan (``velodyne``) or the annotated PNG
    (``annotated``); valid pixels ``1e-3 < gt < 80`` m inside ``crop``; the prediction is
    clamped to ``[1e-3, 80]`` m; per-image metrics averaged over images.

    Raises:
        DataError: unreadable files, or a prediction whose size differs from the ground truth.
    """
    average = MetricAverager(ESTIMATION_METRICS)
    for number, item in enumerate(items):
        try:
            rgb = read_rgb(item.rgb)
        except InputError as exc:
            raise DataError(str(exc)) from None
        gt = datasets.read_eigen_gt(item, raw_root)
        pred = estimate([rgb])[0]
        if pred.shape != gt.shape:
            raise DataError(f"{item.rgb}: prediction is {pred.shape[1]}x{pred.shape[0]} but ground truth is "
                            f"{gt.shape[1]}x{gt.shape[0]}")
        average.add(estimation_metrics(gt, pred, crop_mask(gt.shape, crop), median_scaling))
        if progress:
            progress(number + 1, len(items))
    protocol = {
        "task": "monocular depth estimation",
        "split": f"eigen test ({len(items)} frames, {gt_kind} ground truth)",
        "ground_truth": ("raw velodyne projected with KITTI calibration, depth = velodyne x, nearest point per pixel"
                         if gt_kind == "velodyne" else "KITTI annotated depth (data_depth_annotated)"),
        "crop": crop,
        "valid_gt_m": [1e-3, 80.0],
        "pred_clamp_m": [1e-3, 80.0],
        "median_scaling": median_scaling,
    }
    return EvalResult(average.result(), average.count, average.skipped, protocol)


# ----------------------------------------------------------------------------- completion


def evaluate_completion(complete: CompleteFn, samples: list[datasets.DepthSample],
                        progress: ProgressFn | None = None, split: str = "val_selection_cropped") -> EvalResult:
    """KITTI devkit metrics of ``complete`` run on each sample's velodyne_raw input."""
    average = MetricAverager(COMPLETION_METRICS)
    for number, sample in enumerate(samples):
        try:
            sparse = read_kitti_depth(sample.sparse)
            gt = read_kitti_depth(sample.dense)
        except InputError as exc:
            raise DataError(str(exc)) from None
        pred = complete([sparse])[0]
        if pred.shape != gt.shape:
            raise DataError(f"{sample.sparse}: prediction size {pred.shape} differs from ground truth {gt.shape}")
        average.add(completion_metrics(gt, pred))
        if progress:
            progress(number + 1, len(samples))
    return EvalResult(average.result(), average.count, average.skipped, _completion_protocol(split, len(samples)))


def _completion_protocol(split: str, frames: int) -> dict[str, object]:
    return {
        "task": "depth completion",
        "split": f"{split} ({frames} frames)",
        "protocol": "KITTI depth devkit: pixels with gt > 0, per-image metrics averaged over images",
        "units": "RMSE/MAE mm, iRMSE/iMAE 1/km, log metrics on metres",
        "crop": "none",
        "zero_predictions": "filled from the nearest non-zero prediction pixel",
        "median_scaling": False,
    }


def pair_folders(pred_dir: Path, gt_dir: Path) -> list[tuple[Path, Path]]:
    """Pair ``*.png`` predictions with ``*.png`` ground truth by sorted file name.

    Raises:
        DataError: a folder is missing or the counts differ.
    """
    for folder, what in ((pred_dir, "--pred"), (gt_dir, "--gt")):
        if not Path(folder).is_dir():
            raise DataError(f"{folder}: {what} folder not found")
    preds, gts = sorted(Path(pred_dir).glob("*.png")), sorted(Path(gt_dir).glob("*.png"))
    if len(preds) != len(gts) or not preds:
        raise DataError(f"{pred_dir} holds {len(preds)} PNG predictions but {gt_dir} holds {len(gts)} ground-truth "
                        "PNGs; they are paired by sorted file name, so the counts must match (and be > 0)")
    return list(zip(preds, gts))


def score_folders(pred_dir: Path, gt_dir: Path, progress: ProgressFn | None = None) -> EvalResult:
    """Devkit metrics of a folder of KITTI-encoded predictions against a folder of ground truth."""
    pairs = pair_folders(pred_dir, gt_dir)
    average = MetricAverager(COMPLETION_METRICS)
    for number, (pred_path, gt_path) in enumerate(pairs):
        try:
            pred, gt = read_kitti_depth(pred_path), read_kitti_depth(gt_path)
        except InputError as exc:
            raise DataError(str(exc)) from None
        if pred.shape != gt.shape:
            raise DataError(f"{pred_path}: {pred.shape[1]}x{pred.shape[0]} but {gt_path} is {gt.shape[1]}x{gt.shape[0]}")
        average.add(completion_metrics(gt, pred))
        if progress:
            progress(number + 1, len(pairs))
    return EvalResult(average.result(), average.count, average.skipped,
                      _completion_protocol(f"folders {pred_dir} vs {gt_dir}", len(pairs)))
