"""Validation during training: both tasks on held-out frames, the numbers ``log.jsonl`` records."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..data import DepthSample, read_frame, read_lidar_mask
from ..eigen import EigenItem, index_eigen, read_eigen_list
from ..errors import DataError
from ..evaluate import evaluate_estimation
from ..inference import DepthPredictor
from ..metrics import MetricAverager, completion_metrics, estimation_metrics
from ..models import DepthModel
from ..transforms import depth_to_tensor, normalize_contrast, rgb_to_tensor
from .data import TrainSources, bottom_centre_crop, fit_to_shape, simulated_scan_mask, synthetic_sparse


@torch.no_grad()
def validate(model: DepthModel, val: dict[str, list[DepthSample]], sources: TrainSources,
             crop_hw: tuple[int, int], device: torch.device) -> dict[str, dict[str, float]]:
    """Both tasks on held-out frames (bottom-centre crops of the training crop size).

    Estimation: AbsRel, RMSE (m), delta1 on pixels with 1e-3 < gt < 80 m. Completion (full
    arch only): RMSE, MAE in mm on gt > 0, input = real velodyne_raw (KITTI) or the eq. 2
    sparse depth (Virtual KITTI, fixed mask per frame). Virtual KITTI sky is not scored.

    Returns:
        ``{domain: {metric: value}}``.
    """
    was_training = model.training
    model.eval()
    max_depth_m = model.config.max_depth_m
    results = {}
    for domain, samples in val.items():
        estimate = MetricAverager(("abs_rel", "rmse", "delta1"))
        complete = MetricAverager(("rmse_mm", "mae_mm"))
        for number, sample in enumerate(samples):
            frame = read_frame(sample, max_depth_m)
            height = min(crop_hw[0], frame.rgb.shape[0]) // model.config.stride * model.config.stride
            width = min(crop_hw[1], frame.rgb.shape[1]) // model.config.stride * model.config.stride
            if frame.sparse_m is not None:
                lidar = frame.sparse_m
            else:
                rng = np.random.default_rng([number])
                mask = (fit_to_shape(read_lidar_mask(sources.lidar_masks[number % len(sources.lidar_masks)]),
                                              frame.dense_m.shape)
                        if sources.lidar_masks else simulated_scan_mask(frame.dense_m.shape, rng))
                lidar = synthetic_sparse(frame.dense_m, mask, frame.sky)
            gt = np.where(frame.sky, 0.0, frame.dense_m) if frame.sky is not None else frame.dense_m
            seen = normalize_contrast(frame.rgb, model.config.rgb_contrast_std)  # as inference sees it
            rgb, gt, lidar = (bottom_centre_crop(a, height, width) for a in (seen, gt, lidar))
            pred = model.estimate(rgb_to_tensor([rgb]).to(device))[0, 0].float().cpu().numpy()
            estimate.add(estimation_metrics(gt, pred))
            if model.can_complete:
                done = model.complete(depth_to_tensor([lidar]).to(device))[0, 0].float().cpu().numpy()
                complete.add(completion_metrics(gt, done))
        results[domain] = {f"estimate_{k}": v for k, v in estimate.result().items()}
        if model.can_complete:
            results[domain].update({f"complete_{k}": v for k, v in complete.result().items()})
    model.train(was_training)
    return results


def real_val_items(split_file: str | Path, raw_root: str | Path | None) -> tuple[list[EigenItem], Path]:
    """The frames of a real validation list and their KITTI raw root (default: beside the list).

    Raises:
        DataError: a missing list or root, or no usable frame.
    """
    split_file = Path(split_file)
    root = Path(raw_root) if raw_root else split_file.parent / "kitti_raw"
    if not root.is_dir():
        raise DataError(f"{root}: KITTI raw root of the real validation frames not found; put their raw tree "
                        "there or give it as real_val_root in the --config file")
    items, _ = index_eigen(read_eigen_list(split_file), root)
    return items, root


def validate_real(model: DepthModel, items: list[EigenItem], raw_root: Path,
                  device: torch.device) -> dict[str, float]:
    """Eigen-protocol estimation on real frames at full size: Abs Rel, Sq Rel, RMSE, RMSE log, delta.

    Runs ``depthmt estimate``'s own path (:class:`~depthcli.inference.DepthPredictor`, fp32) on
    an eval-mode copy of ``model``, so training is untouched.
    """
    metrics = evaluate_estimation(DepthPredictor(model, device, "fp32").estimate, items, raw_root).metrics
    return {f"estimate_{k}": v for k, v in metrics.items()}


class Validator:
    """What a validation step does: held-out training-domain frames, real frames, selection.

    ``run`` returns ``{domain: {metric: value}}`` (domain ``real`` for ``cfg.real_val``) and,
    with ``cfg.select_by``, writes ``best.pt`` (weights only) whenever that metric improves.
    """

    BEST_NAME = "best.pt"

    def __init__(self, cfg, model_config, splits, device: torch.device, out: Path):
        self.cfg, self.model_config, self.splits, self.device, self.out = cfg, model_config, splits, device, out
        self.real = real_val_items(cfg.real_val, cfg.real_val_root) if cfg.real_val else None
        self.best: float | None = None

    def due(self, done: int) -> bool:
        return bool(self.splits.val or self.real) and (done % self.cfg.val_every == 0 or done == self.cfg.steps)

    def run(self, state, step: int) -> dict[str, dict[str, float]]:
        from . import run_folder
        from .config import SELECT_BY

        results = validate(state.model, self.splits.val, self.splits.sources, self.cfg.crop_hw, self.device) \
            if self.splits.val else {}
        if self.real is not None:
            items, root = self.real
            results["real"] = validate_real(state.model, items, root, self.device)
        if self.cfg.select_by is not None:
            metric, higher_is_better = SELECT_BY[self.cfg.select_by]
            value = results["real"][metric]
            if self.best is None or (value > self.best if higher_is_better else value < self.best):
                self.best = value
                run_folder.save(self.out / self.BEST_NAME, step, self.cfg, self.model_config, self.splits, state,
                                self.device, training_state=False)
                results["real"]["selected"] = 1.0
        return results
