"""Completion of inputs denser than a scan: a share of each frame's annotated depth in, the rest scored.

    python benchmarks/dense_input.py VAL_DIR [--share 0.25] [--weights NAME|PATH ...] [--bracket]

VAL_DIR is a folder in the val_selection_cropped layout (e.g. a `depthmt synth` test tree's
``kitti/depth_selection/val_selection_cropped``); its ``groundtruth_depth`` PNGs are split
per pixel (seed 0) into input and target. Prints RMSE / MAE mm (devkit protocol) for every
classical baseline and each model (default: the default weights) as ``depthmt complete`` runs it
(row brackets where the input does not look like a scan: here always); with ``--bracket`` also
each model with ``complete(..., bracket=False)`` and ``bracket=True``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from depthcli.baselines import BASELINES
from depthcli.errors import DataError, main_reporting_errors
from depthcli.evaluate import denser_input
from depthcli.inference import load_model
from depthcli.io import read_kitti_depth
from depthcli.metrics import MetricAverager, completion_metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("val_dir", type=Path)
    parser.add_argument("--share", type=float, default=0.25)
    parser.add_argument("--weights", action="append", default=None)
    parser.add_argument("--bracket", action="store_true", help="also score each model with bracket=False and =True")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    pairs = [denser_input(read_kitti_depth(path), args.share, rng)
             for path in sorted((args.val_dir / "groundtruth_depth").glob("*.png"))]
    if not pairs:
        raise DataError(f"{args.val_dir}/groundtruth_depth: no PNGs; VAL_DIR is a folder in the "
                        "val_selection_cropped layout")
    methods = dict(BASELINES)
    for name in args.weights or [None]:
        predictor = load_model(name, "cpu", "fp32")
        methods[str(name or "default")] = lambda sparse, p=predictor: p.complete([sparse])[0]
        for bracket in (False, True) if args.bracket else ():
            methods[f"{name or 'default'}, bracket={bracket}"] = \
                lambda sparse, p=predictor, b=bracket: p.complete([sparse], bracket=b)[0]
    print(f"{len(pairs)} frames, {args.share:.0%} of the annotated depth in\n\n| method | RMSE [mm] | MAE [mm] |\n|---|---|---|")
    for name, fill in methods.items():
        average = MetricAverager(("rmse_mm", "mae_mm"))
        for sparse, target in pairs:
            average.add(completion_metrics(target, fill(sparse)))
        result = average.result()
        print(f"| {name} | {result['rmse_mm']:.0f} | {result['mae_mm']:.0f} |")


if __name__ == "__main__":
    main_reporting_errors(main)
