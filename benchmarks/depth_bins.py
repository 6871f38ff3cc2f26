"""Monocular depth on the real frames, by ground-truth distance: where the error is.

    python ../shared/realval/build.py SETS
    python benchmarks/depth_bins.py SETS [--weights NAME|PATH] [--split-file LIST]

For the pixels the Eigen protocol scores (velodyne ground truth, Garg crop, 1e-3 < gt < 80 m),
grouped by ground-truth depth: the median and the 10th / 90th percentiles of predicted / true
depth, and Abs Rel, pooled over the frames (> 1 = predicted too far). ``--split-file`` scores only the
frames of an Eigen-style list over SETS/estimation/kitti_raw (e.g. those a model was not fitted to).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from depthcli.eigen import index_eigen, read_eigen_gt, read_eigen_list
from depthcli.inference import load_model
from depthcli.io import read_rgb
from depthcli.metrics import EIGEN_MAX_DEPTH_M, EIGEN_MIN_DEPTH_M, crop_mask

BINS_M = ((0, 8), (8, 15), (15, 25), (25, 40), (40, 80))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", type=Path)
    parser.add_argument("--weights", default=None)
    parser.add_argument("--split-file", type=Path, default=None,
                        help="an Eigen-style list of some of the frames [SETS/estimation/split.txt]")
    parser.add_argument("--no-road-ceiling", action="store_true", help="the networks' answer, without the road ceiling")
    args = parser.parse_args()
    raw = args.sets / "estimation" / "kitti_raw"
    items, _ = index_eigen(read_eigen_list(args.split_file or args.sets / "estimation" / "split.txt"), raw)
    predictor = load_model(args.weights, device="cpu", precision="fp32")
    pairs = []
    for item in items:
        gt = read_eigen_gt(item, raw)
        pred = predictor.estimate([read_rgb(item.rgb)], road_ceiling=not args.no_road_ceiling)[0]
        valid = (gt > EIGEN_MIN_DEPTH_M) & (gt < EIGEN_MAX_DEPTH_M) & crop_mask(gt.shape, "garg")
        pairs.append(np.stack([np.clip(pred[valid], EIGEN_MIN_DEPTH_M, EIGEN_MAX_DEPTH_M), gt[valid]], 1))
    pred, gt = np.concatenate(pairs).T
    label = f"{args.weights or 'default weights'}{', no road ceiling' if args.no_road_ceiling else ''}"
    print(f"{label}: predicted / true depth by true depth, {len(items)} frames\n")
    print("| true depth | pixels | median | p10 | p90 | Abs Rel |")
    print("|---|---|---|---|---|---|")
    for low, high in BINS_M:
        k = (gt >= low) & (gt < high)
        ratio = pred[k] / gt[k]
        print(f"| {low}-{high} m | {k.sum()} | {np.median(ratio):.2f} | {np.quantile(ratio, 0.1):.2f} | "
              f"{np.quantile(ratio, 0.9):.2f} | {np.mean(np.abs(ratio - 1)):.3f} |")


if __name__ == "__main__":
    main()
