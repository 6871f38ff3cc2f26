"""Completion of random subsets of a scan, on the rings and between them, by the reach of the row fills.

    python benchmarks/ring_subsets.py VAL_DIR [VAL_DIR ...] --share 0.5 [--reach 0,2,4,12] [--weights W]
    python benchmarks/ring_subsets.py SETS/completion/rand50 --as-is [--frames a,b]   # realval's sets
    python benchmarks/ring_subsets.py VAL_DIR --annotated --share 0.25 --reach 0,12       # denser depth in

Each VAL_DIR is a folder in the val_selection_cropped layout. By default its ``velodyne_raw`` scans are
thinned to a random ``--share`` of their returns (seed 0, frames in name order, one generator for all
folders) and scored twice: at the held-out returns (on the rings, as realval's random protocols score)
and at the annotated ``groundtruth_depth`` off the scan's returns (between the rings). ``--as-is`` takes
the folder's ``velodyne_raw`` as the input and its ``groundtruth_depth`` as the held-out truth (realval's
completion sets). ``--annotated`` takes a random ``--share`` of the annotated depth instead, scored at the
rest of it, with the reach on whatever kind the input is (``row_fills`` keeps it off such inputs: this
shows why). Prints RMSE / MAE mm (devkit protocol) for DG's answer alone (``complete(...,
bracket=False)``), the row brackets alone (reach 0) and each reach of ``depthcli.fills.row_fills``
(``depthmt complete``'s default on such inputs is the reach ``depthcli.fills.REACH_PX``).
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

import numpy as np
import torch

from depthcli.errors import DataError, main_reporting_errors
from depthcli.fills import row_bracket, row_fills, row_reach
from depthcli.inference import load_model
from depthcli.io import read_kitti_depth
from depthcli.metrics import MetricAverager, completion_metrics


def frames(val_dir: Path, chosen: set[str] | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(scan, annotated depth) per frame of one folder, in name order."""
    out = []
    for truth in sorted((val_dir / "groundtruth_depth").glob("*.png")):
        if chosen is None or truth.name.split("_groundtruth_depth")[0] in chosen:
            scan = val_dir / "velodyne_raw" / truth.name.replace("groundtruth_depth", "velodyne_raw")
            out.append((read_kitti_depth(scan), read_kitti_depth(truth)))
    if not out:
        raise DataError(f"{val_dir}/groundtruth_depth: no PNGs{' of the --frames given' if chosen else ''}; "
                        "VAL_DIR is a folder in the val_selection_cropped layout")
    return out


def forced_reach(sparse: torch.Tensor, dense: torch.Tensor, reach_px: int) -> torch.Tensor:
    """The row brackets, then the reach on every other pixel, whatever kind of input ``sparse`` is."""
    bracketed = row_bracket(sparse, dense)
    return torch.where(bracketed != dense, bracketed, row_reach(sparse, dense, reach_px))


def score(outputs: list[np.ndarray], truths: list[np.ndarray]) -> str:
    averager = MetricAverager(("rmse_mm", "mae_mm"))
    for output, truth in zip(outputs, truths):
        averager.add(completion_metrics(truth, output))
    result = averager.result()
    return f"{result['rmse_mm']:.0f} / {result['mae_mm']:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("val_dirs", type=Path, nargs="+")
    parser.add_argument("--share", type=float, default=0.5, help="share of each scan's returns kept as the input")
    parser.add_argument("--as-is", action="store_true", help="the folders' velodyne_raw is the input (realval)")
    parser.add_argument("--annotated", action="store_true", help="a share of the annotated depth is the input")
    parser.add_argument("--frames", default=None, metavar="NAME,...", help="only these frames (name prefixes)")
    parser.add_argument("--reach", default="0,2,3,4,6,8,12", help="reaches (px) to score; 0 = brackets only")
    parser.add_argument("--weights", default=None, help="manifest name or checkpoint [default weights]")
    args = parser.parse_args()
    reaches = [int(r) for r in args.reach.split(",")]
    chosen = set(args.frames.split(",")) if args.frames else None
    rng = np.random.default_rng(0)
    inputs, held, between = [], [], []
    for val_dir in args.val_dirs:
        for scan, annotated in frames(val_dir, chosen):
            if args.as_is or args.annotated:
                if args.annotated:
                    keep = (annotated > 0) & (rng.random(annotated.shape) < args.share)
                    scan, annotated = np.where(keep, annotated, 0).astype(np.float32), np.where(keep, 0, annotated)
                inputs.append(scan)
                held.append(annotated)
                continue
            sparse = np.where(rng.random(scan.shape) < args.share, scan, 0).astype(np.float32)
            inputs.append(sparse)
            held.append(np.where(sparse > 0, 0, scan))
            between.append(np.where(scan > 0, 0, annotated))
    predictor = load_model(args.weights, "cpu", "fp32")
    answers = predictor.complete(inputs, bracket=False)
    rows = {"DG alone (--no-bracket)": answers}
    for reach in reaches:
        if reach == 0:
            fill = row_bracket
        elif args.annotated:  # the reach forced on where row_fills' kind test would keep it off
            fill = functools.partial(forced_reach, reach_px=reach)
        else:
            fill = lambda s, d, r=reach: row_fills(s, d, reach_px=r)
        name = "brackets only" if reach == 0 else f"reach {reach} px"
        rows[name] = [np.where(sparse > 0, sparse, fill(torch.from_numpy(sparse)[None, None],
                                                        torch.from_numpy(answer)[None, None])[0, 0].numpy())
                      for sparse, answer in zip(inputs, answers)]
    single = args.as_is or args.annotated
    columns = ["held-out returns" if not args.annotated else "held-out annotated depth"] + (
        [] if single else ["annotated depth between the rings"])
    print(f"{len(inputs)} frames, RMSE / MAE mm\n")
    print("| | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    for name, outputs in rows.items():
        cells = [score(outputs, held)] + ([] if single else [score(outputs, between)])
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main_reporting_errors(main)
