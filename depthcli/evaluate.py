"""The two benchmark protocols: Eigen-split monocular estimation and KITTI devkit completion.

Each ``evaluate_*`` function takes a prediction function (numpy in, numpy out) so the same code
scores a trained model, a classical baseline or another tool's saved outputs. Results carry
the protocol (split, crop, caps, scaling) next to the numbers.

Baselines (classical, no learning; used as reference rows): the completion fills of
:mod:`depthcli.baselines` (``nearest``, ``linear``, ``rowcol``, ``ipbasic``) and, for
estimation, ``mean``: a constant depth everywhere (the train-set mean, ``--mean-depth``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .data import DepthSample
from .eigen import EigenItem, read_eigen_gt
from .errors import DataError, InputError
from .io import read_kitti_depth, read_rgb
from .projection import read_calib_camera
from .road import road_depth
from .metrics import (COMPLETION_METRICS, ESTIMATION_METRICS, ESTIMATION_PROTOCOLS, MetricAverager,
                      completion_metrics, crop_mask, estimation_metrics)
from .sensors import CAMERA_HEIGHT_M, KITTI_CY, KITTI_FY, KITTI_HEIGHT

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


def mean_depth_estimator(mean_depth_m: float) -> EstimateFn:
    """The 'train set mean' baseline: every pixel predicts ``mean_depth_m``."""
    return lambda rgbs: [np.full(rgb.shape[:2], mean_depth_m, dtype=np.float32) for rgb in rgbs]


def ground_plane_depth(height: int, width: int, cap_m: float, camera_height_m: float = CAMERA_HEIGHT_M) -> np.ndarray:
    """Depth of a flat road seen by KITTI's colour camera, ``height x width`` float32 metres.

    Row ``v`` below the horizon sees the road at ``fy * camera_height_m / (v - cy)`` (KITTI's
    focal length and principal point scaled to ``height``; KITTI's camera is 1.65 m high); rows
    at or above the horizon, and anything farther than ``cap_m``, get ``cap_m``. It depends on
    the row alone.
    """
    scale = height / KITTI_HEIGHT
    column = np.minimum(road_depth(height, KITTI_FY * scale, KITTI_CY * scale, camera_height_m), cap_m).astype(np.float32)
    return np.repeat(column[:, None], width, axis=1)


def ground_plane_estimator(cap_m: float, camera_height_m: float = CAMERA_HEIGHT_M) -> EstimateFn:
    """The 'flat road' baseline (:func:`ground_plane_depth`): geometry of the camera, no image content."""
    return lambda rgbs: [ground_plane_depth(rgb.shape[0], rgb.shape[1], cap_m, camera_height_m) for rgb in rgbs]


# ----------------------------------------------------------------------------- estimation


def evaluate_estimation(estimate: EstimateFn, items: list[EigenItem], raw_root: Path,
                        crop: str | None = None, median_scaling: bool = False, protocol: str = "eigen",
                        progress: ProgressFn | None = None, calib_fx: bool = False) -> EvalResult:
    """Eigen-split metrics over ``items``, under ``protocol`` (``eigen`` or ``eigen_benchmark``).

    With ``calib_fx``, ``estimate`` is called as ``estimate([rgb], fx=[fx], cy=[cy])`` with each
    frame's calibrated focal length and principal point row (``P_rect_0c[0, 0]`` and ``[1, 2]``
    of its date), as ``depthmt estimate --intrinsics`` would be used on that camera.

    Ground truth is each item's projected velodyne scan or annotated PNG (whichever the index
    found); valid pixels and the default crop come from the protocol
    (:data:`depthcli.metrics.ESTIMATION_PROTOCOLS`); the prediction is clamped to
    ``[1e-3, 80]`` m; per-image metrics averaged over images.

    Raises:
        DataError: unreadable files, or a prediction whose size differs from the ground truth.
    """
    rules = ESTIMATION_PROTOCOLS[protocol]
    crop = rules.crop if crop is None else crop
    average = MetricAverager(ESTIMATION_METRICS)
    gt_kinds = set()
    for number, item in enumerate(items):
        try:
            rgb = read_rgb(item.rgb)
        except InputError as exc:
            raise DataError(str(exc)) from None
        gt = read_eigen_gt(item, raw_root)
        gt_kinds.add("annotated" if item.annotated is not None else "velodyne")
        if calib_fx:
            fx, cy = read_calib_camera(raw_root / item.frame.date, item.frame.camera)
            pred = estimate([rgb], fx=[fx], cy=[cy])[0]
        else:
            pred = estimate([rgb])[0]
        if pred.shape != gt.shape:
            raise DataError(f"{item.rgb}: prediction is {pred.shape[1]}x{pred.shape[0]} but ground truth is "
                            f"{gt.shape[1]}x{gt.shape[0]}")
        average.add(estimation_metrics(gt, pred, crop_mask(gt.shape, crop), median_scaling, rules.gt_range_m))
        if progress:
            progress(number + 1, len(items))
    gt_kind = "/".join(sorted(gt_kinds)) or rules.gt_source
    ground_truth = {"velodyne": "raw velodyne projected with KITTI calibration, depth = velodyne x, nearest point "
                                "per pixel", "annotated": "KITTI annotated depth (data_depth_annotated)"}
    return EvalResult(average.result(), average.count, average.skipped, _estimation_protocol(
        rules, f"eigen test list ({len(items)} frames, {gt_kind} ground truth)",
        ground_truth.get(gt_kind, gt_kind), crop, median_scaling))


def _estimation_protocol(rules, split: str, ground_truth: str, crop: str, median_scaling: bool) -> dict[str, object]:
    low, high = rules.gt_range_m
    return {
        "task": "monocular depth estimation",
        "protocol": f"{rules.name}: {rules.description}",
        "split": split,
        "ground_truth": ground_truth,
        "crop": crop,
        "valid_gt_m": f"{low:g} < gt < {high:g}",
        "pred_clamp_m": [1e-3, 80.0],
        "median_scaling": median_scaling,
        "units": "Abs Rel, Sq Rel, RMSE log as fractions; RMSE in m; delta as fractions of pixels",
    }


def score_estimation_folders(pred_dir: Path, gt_dir: Path, crop: str | None = None, median_scaling: bool = False,
                             protocol: str = "eigen", progress: ProgressFn | None = None) -> EvalResult:
    """Eigen metrics of a folder of KITTI 16-bit PNG predictions against ground-truth PNGs.

    Pairs by file name (:func:`pair_folders`); metrics per image, then averaged.

    Raises:
        DataError: missing folders, unpaired files, unreadable files, or a size mismatch.
    """
    rules = ESTIMATION_PROTOCOLS[protocol]
    crop = rules.crop if crop is None else crop
    pairs = pair_folders(pred_dir, gt_dir)
    average = MetricAverager(ESTIMATION_METRICS)
    for number, (pred_path, gt_path) in enumerate(pairs):
        pred, gt = _read_pair(pred_path, gt_path)
        average.add(estimation_metrics(gt, pred, crop_mask(gt.shape, crop), median_scaling, rules.gt_range_m))
        if progress:
            progress(number + 1, len(pairs))
    return EvalResult(average.result(), average.count, average.skipped, _estimation_protocol(
        rules, f"folders {pred_dir} vs {gt_dir} ({len(pairs)} frames)", f"KITTI 16-bit PNGs in {gt_dir}", crop,
        median_scaling))


# ----------------------------------------------------------------------------- completion


def denser_input(gt: np.ndarray, share: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(input, target)``: a random ``share`` of ``gt``'s depth pixels (metres, 0 = none) as a
    completion's input, denser than a scan, and the rest of them as its target."""
    keep = (gt > 0) & (rng.random(gt.shape) < share)
    return np.where(keep, gt, 0).astype(np.float32), np.where(keep, 0, gt).astype(np.float32)


def evaluate_completion(complete: CompleteFn, samples: list[DepthSample],
                        progress: ProgressFn | None = None, split: str = "val_selection_cropped",
                        denser_share: float | None = None) -> EvalResult:
    """KITTI devkit metrics of ``complete`` run on each sample's velodyne_raw input.

    ``denser_share``: instead, a random share of each frame's ground truth in and the rest
    scored (:func:`denser_input`, one generator seeded 0 over the samples in order: the split of
    ``benchmarks/dense_input.py``).
    """
    average = MetricAverager(COMPLETION_METRICS)
    rng = np.random.default_rng(0)
    for number, sample in enumerate(samples):
        try:
            gt = read_kitti_depth(sample.dense)
            if denser_share is None:
                sparse = read_kitti_depth(sample.sparse)
            else:
                sparse, gt = denser_input(gt, denser_share, rng)
        except InputError as exc:
            raise DataError(str(exc)) from None
        pred = complete([sparse])[0]
        if pred.shape != gt.shape:
            raise DataError(f"{sample.sparse}: prediction size {pred.shape} differs from ground truth {gt.shape}")
        average.add(completion_metrics(gt, pred))
        if progress:
            progress(number + 1, len(samples))
    return EvalResult(average.result(), average.count, average.skipped, _completion_protocol(split, len(samples)))


def completion_rows(methods: dict[str, CompleteFn], samples: list[DepthSample], classical: Sequence[str],
                    models: Sequence[str]) -> list[str]:
    """The benchmarks' table cells for one test folder: ``"RMSE / MAE"`` (mm, :func:`evaluate_completion`)
    of each of ``methods``, then each of ``models`` over the best of the ``classical`` fills (RMSE and MAE
    each against its own best)."""
    scores = {}
    for name, complete in methods.items():
        metrics = evaluate_completion(complete, samples).metrics
        scores[name] = (metrics["rmse_mm"], metrics["mae_mm"])
    best = [min(scores[name][k] for name in classical) for k in (0, 1)]
    return (["{:.0f} / {:.0f}".format(*scores[name]) for name in methods]
            + [" / ".join(f"{scores[model][k] / best[k]:.2f}" for k in (0, 1)) for model in models])


def completion_table(first: str, methods: Sequence[str], models: Sequence[str], rows: list[list[str]]) -> str:
    """A markdown table of :func:`completion_rows` rows, each led by its test's name (column ``first``)."""
    header = [first, *methods] + [f"{model} / best classical" for model in models]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def _completion_protocol(split: str, frames: int) -> dict[str, object]:
    return {
        "task": "depth completion",
        "split": f"{split} ({frames} frames)",
        "protocol": "KITTI depth devkit: pixels with gt > 0, per-image metrics averaged over images",
        "units": "leaderboard units: RMSE/MAE mm, iRMSE/iMAE 1/km, SILog x 100, abs rel and sq rel in %; "
                 "log MAE/RMSE on metres",
        "crop": "none",
        "zero_predictions": "filled as the devkit's interpolateBackground does",
        "median_scaling": False,
    }


#: the tag of a val_selection_cropped name: ``<drive>_<tag>_<frame>_image_0X`` with tag image,
#: velodyne_raw or groundtruth_depth; a prediction named after a frame's image or velodyne_raw
#: file pairs with that frame's groundtruth_depth file
_SELECTION_TAG = re.compile(r"_(groundtruth_depth|velodyne_raw|image)_(?=\d{10}_image_0\d$)")
#: unpaired names shown in an error before "..."
SHOWN_NAMES = 3


def _pair_key(path: Path) -> str:
    return _SELECTION_TAG.sub("_", path.stem)


def _by_key(folder: Path, what: str) -> dict[str, Path]:
    files = sorted(Path(folder).glob("*.png"))
    if not files:
        raise DataError(f"{folder}: no PNG files in the {what} folder")
    keyed = {_pair_key(path): path for path in files}
    if len(keyed) < len(files):
        clash = next(p for p in files if keyed[_pair_key(p)] != p)
        raise DataError(f"{clash} and {keyed[_pair_key(clash)]} are the same frame; keep one of them in {folder}")
    return keyed


def _names(keys: list[str], files: dict[str, Path]) -> str:
    shown = ", ".join(files[key].name for key in keys[:SHOWN_NAMES])
    return shown + (f" and {len(keys) - SHOWN_NAMES} more" if len(keys) > SHOWN_NAMES else "")


def pair_folders(pred_dir: Path, gt_dir: Path) -> list[tuple[Path, Path]]:
    """Pair ``*.png`` predictions with ``*.png`` ground truth by file name, in sorted order.

    Names pair when equal, or equal but for a val_selection_cropped tag (``..._velodyne_raw_...``
    or ``..._image_...`` with ``..._groundtruth_depth_...``). Every file must have its partner:
    pairing by position would score one frame's prediction against another frame.

    Raises:
        DataError: a folder is missing or holds no PNG, or files without a partner (named).
    """
    for folder, what in ((pred_dir, "--pred"), (gt_dir, "--gt")):
        if not Path(folder).is_dir():
            raise DataError(f"{folder}: {what} folder not found")
    preds, gts = _by_key(pred_dir, "--pred"), _by_key(gt_dir, "--gt")
    lonely_preds, lonely_gts = sorted(set(preds) - set(gts)), sorted(set(gts) - set(preds))
    if lonely_preds or lonely_gts:
        parts = ([f"{len(lonely_preds)} predictions in {pred_dir} have no ground truth of the same name "
                  f"({_names(lonely_preds, preds)})"] if lonely_preds else []) + (
                 [f"{len(lonely_gts)} ground-truth files in {gt_dir} have no prediction ({_names(lonely_gts, gts)})"]
                 if lonely_gts else [])
        raise DataError("; ".join(parts) + "; predictions and ground truth are paired by file name")
    return [(preds[key], gts[key]) for key in sorted(preds)]


def require_scored(result: EvalResult, what: str) -> EvalResult:
    """``result`` if it scored at least one frame.

    Raises:
        DataError: no frame had valid ground truth (e.g. all-zero PNGs), or there was none.
    """
    if result.frames == 0:
        reason = (f"none of its {result.skipped} frames has a valid ground-truth pixel" if result.skipped
                  else "it holds no frame to score")
        raise DataError(f"{what}: nothing scored: {reason}; check the ground truth")
    return result


def score_folders(pred_dir: Path, gt_dir: Path, progress: ProgressFn | None = None) -> EvalResult:
    """Devkit metrics of a folder of KITTI-encoded predictions against a folder of ground truth."""
    pairs = pair_folders(pred_dir, gt_dir)
    average = MetricAverager(COMPLETION_METRICS)
    for number, (pred_path, gt_path) in enumerate(pairs):
        pred, gt = _read_pair(pred_path, gt_path)
        average.add(completion_metrics(gt, pred))
        if progress:
            progress(number + 1, len(pairs))
    return EvalResult(average.result(), average.count, average.skipped,
                      _completion_protocol(f"folders {pred_dir} vs {gt_dir}", len(pairs)))


def _read_pair(pred_path: Path, gt_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI-encoded prediction and its ground truth, refusing a size mismatch."""
    try:
        pred, gt = read_kitti_depth(pred_path), read_kitti_depth(gt_path)
    except InputError as exc:
        raise DataError(str(exc)) from None
    if pred.shape != gt.shape:
        raise DataError(f"{pred_path}: {pred.shape[1]}x{pred.shape[0]} but {gt_path} is {gt.shape[1]}x{gt.shape[0]}; "
                        "predictions must have the ground truth's size")
    return pred, gt
