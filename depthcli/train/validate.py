"""Validation during training: both tasks on held-out frames, the numbers ``log.jsonl`` records."""

from __future__ import annotations

import numpy as np
import torch

from ..data import DepthSample, read_frame, read_lidar_mask
from ..metrics import MetricAverager, completion_metrics, estimation_metrics
from ..models import DepthModel
from ..transforms import depth_to_tensor, rgb_to_tensor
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
            rgb, gt, lidar = (bottom_centre_crop(a, height, width) for a in (frame.rgb, gt, lidar))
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
