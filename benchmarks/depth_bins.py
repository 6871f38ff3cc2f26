"""Monocular depth on the real frames, by ground-truth distance: where the error is.

    python ../shared/realval/build.py SETS
    python benchmarks/depth_bins.py SETS [--weights NAME|PATH] [--split-file LIST] [--by-surface | --by-prediction]

For the pixels the Eigen protocol scores (velodyne ground truth, Garg crop, 1e-3 < gt < 80 m),
grouped by ground-truth depth: the median and the 10th / 90th percentiles of predicted / true
depth, and Abs Rel, pooled over the frames (> 1 = predicted too far). ``--split-file`` scores only the
frames of an Eigen-style list over SETS/estimation/kitti_raw (e.g. those a model was not fitted to).

``--by-surface`` splits each bin into *road* pixels (the truth within 15 % of the depth at which a
flat road would be seen in that row by the frame's calibrated camera, 1.65 m high) and *the rest*
(whatever stands above the road: cars, walls, hedges), with each part's share of the frames' summed
absolute relative error: which kind of pixel the error is in.

``--by-prediction`` groups the same pixels by *predicted* depth instead: the median and the 10th / 90th
percentiles of true / predicted (> 1 = the truth is farther) and Abs Rel, then the smallest prediction
and the share of the truth nearer than it: whether a remapping of the answers could help (a median off
1 in some bin), and how near the model ever answers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from depthcli.eigen import index_eigen, read_eigen_gt, read_eigen_list
from depthcli.errors import main_reporting_errors
from depthcli.inference import load_model
from depthcli.io import read_rgb
from depthcli.metrics import EIGEN_MAX_DEPTH_M, EIGEN_MIN_DEPTH_M, crop_mask
from depthcli.projection import read_calib_camera
from depthcli.road import CAMERA_HEIGHT_M, road_depth

BINS_M = ((0, 8), (8, 15), (15, 25), (25, 40), (40, 80))
#: ``--by-prediction``'s bins of predicted depth
PREDICTED_BINS_M = ((0, 5), (5, 8), (8, 15), (15, 25), (25, 40), (40, 80))
#: ``--by-surface``: a pixel is road where its truth is within this fraction of the flat road's depth
ROAD_TOLERANCE = 0.15


def on_road(gt: np.ndarray, fx: float, cy: float) -> np.ndarray:
    """``H x W`` bool: where ``gt`` (metres) is within :data:`ROAD_TOLERANCE` of a flat road's depth
    in its row, for a camera of focal length ``fx`` (square pixels) and principal row ``cy``."""
    road = road_depth(gt.shape[0], fx, cy, CAMERA_HEIGHT_M)[:, None]  # inf at and above the horizon
    with np.errstate(invalid="ignore"):
        return np.abs(gt / road - 1.0) < ROAD_TOLERANCE


def row(label: str, pred: np.ndarray, gt: np.ndarray, total_error: float | None = None) -> str:
    """One table row: pixels, median / p10 / p90 of pred / gt, Abs Rel (and its share of ``total_error``)."""
    if not len(gt):
        return f"| {label} | 0 | - | - | - | - |" + (" - |" if total_error is not None else "")
    ratio = pred / gt
    error = np.abs(ratio - 1)
    cells = (f"| {label} | {len(gt)} | {np.median(ratio):.2f} | {np.quantile(ratio, 0.1):.2f} | "
             f"{np.quantile(ratio, 0.9):.2f} | {error.mean():.3f} |")
    return cells + (f" {error.sum() / total_error:.2f} |" if total_error is not None else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", type=Path)
    parser.add_argument("--weights", default=None)
    parser.add_argument("--split-file", type=Path, default=None,
                        help="an Eigen-style list of some of the frames [SETS/estimation/split.txt]")
    parser.add_argument("--no-road-ceiling", action="store_true", help="the networks' answer, without the road ceiling")
    parser.add_argument("--by-surface", action="store_true",
                        help="split each bin into road pixels and the rest, with each part's share of the error")
    parser.add_argument("--by-prediction", action="store_true",
                        help="bin by predicted depth: true / predicted per bin, and the smallest prediction")
    args = parser.parse_args()
    if args.by_surface and args.by_prediction:
        parser.error("--by-surface and --by-prediction are two tables: give one")
    raw = args.sets / "estimation" / "kitti_raw"
    items, _ = index_eigen(read_eigen_list(args.split_file or args.sets / "estimation" / "split.txt"), raw)
    predictor = load_model(args.weights, device="cpu", precision="fp32")
    pairs = []
    for item in items:
        gt = read_eigen_gt(item, raw)
        pred = predictor.estimate([read_rgb(item.rgb)], road_ceiling=not args.no_road_ceiling)[0]
        valid = (gt > EIGEN_MIN_DEPTH_M) & (gt < EIGEN_MAX_DEPTH_M) & crop_mask(gt.shape, "garg")
        road = on_road(gt, *read_calib_camera(raw / item.frame.date, item.frame.camera))
        pairs.append(np.stack([np.clip(pred[valid], EIGEN_MIN_DEPTH_M, EIGEN_MAX_DEPTH_M), gt[valid], road[valid]], 1))
    pred, gt, road = np.concatenate(pairs).T
    road = road > 0
    label = f"{args.weights or 'default weights'}{', no road ceiling' if args.no_road_ceiling else ''}"
    if args.by_prediction:
        print(f"{label}: true / predicted depth by predicted depth, {len(items)} frames\n")
        print("| predicted depth | pixels | median true / predicted | p10 | p90 | Abs Rel |")
        print("|---|---|---|---|---|---|")
        for low, high in PREDICTED_BINS_M:
            k = (pred >= low) & (pred < high)
            if not k.any():
                print(f"| {low}-{high} m | 0 | - | - | - | - |")
                continue
            ratio = gt[k] / pred[k]
            print(f"| {low}-{high} m | {int(k.sum())} | {np.median(ratio):.2f} | {np.quantile(ratio, 0.1):.2f} | "
                  f"{np.quantile(ratio, 0.9):.2f} | {np.mean(np.abs(pred[k] - gt[k]) / gt[k]):.3f} |")
        nearest = float(pred.min())
        print(f"\nsmallest prediction {nearest:.2f} m; {np.mean(gt < nearest):.1%} of the true depths are nearer")
        return
    print(f"{label}: predicted / true depth by true depth, {len(items)} frames\n")
    if not args.by_surface:
        print("| true depth | pixels | median | p10 | p90 | Abs Rel |")
        print("|---|---|---|---|---|---|")
        for low, high in BINS_M:
            k = (gt >= low) & (gt < high)
            print(row(f"{low}-{high} m", pred[k], gt[k]))
        return
    total = float(np.abs(pred / gt - 1).sum())
    print("| true depth, surface | pixels | median | p10 | p90 | Abs Rel | share of all error |")
    print("|---|---|---|---|---|---|---|")
    for low, high in BINS_M:
        k = (gt >= low) & (gt < high)
        for name, part in (("road", k & road), ("the rest", k & ~road)):
            print(row(f"{low}-{high} m, {name}", pred[part], gt[part], total))


if __name__ == "__main__":
    main_reporting_errors(main)
