"""Completion per simulated LiDAR: a small synthetic test per sensor, every classical fill and the model(s).

    python benchmarks/sensor_sweep.py                       # the four sensors, default weights; ~4 min on 2 cores
    python benchmarks/sensor_sweep.py --lidars vlp-16,os1-128 --lidar-height 2.0 --weights a.pt
    python benchmarks/sensor_sweep.py --work /tmp/sweep     # keep the trees (reused when already there)

For each sensor, ``depthmt synth WORK/NAME --layout kitti --scenes 2 --frames 6 --seed 90000
--lidar NAME`` (the same seed, so the same streets and camera images for every sensor), then
``depthmt eval complete --val-dir WORK/NAME/kitti/depth_selection/val_selection_cropped
[--baseline B]``, run in process with the same code. Annotated ground truth is accumulated from
each sensor's own sweeps, as KITTI's was from its HDL-64E, so a sparser sensor also has sparser
ground truth. Prints a markdown table, one row per sensor: its scan lines and the coverage of
input and ground truth, RMSE / MAE mm per method, and each model's ratio to the best classical fill.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from depthcli.baselines import BASELINES
from depthcli.data import index_val_selection
from depthcli.errors import main_reporting_errors
from depthcli.evaluate import evaluate_completion
from depthcli.sensors import LIDAR_HEIGHT_M, LIDARS
from depthcli.synth import generate

VAL_DIR = Path("kitti/depth_selection/val_selection_cropped")


def make_tree(out: Path, lidar: str, height_m: float, scenes: int, frames: int, seed: int, workers: int) -> dict:
    """``depthmt synth out --layout kitti ...`` unless ``out`` already holds that tree; its stats.json."""
    stats_path = out / "stats.json"
    if stats_path.is_file():
        stats = json.loads(stats_path.read_text())
        wanted = {"lidar": lidar, "lidar_height_m": height_m, "seed": seed, "scenes": scenes, "frames_per_scene": frames}
        if all(stats.get(key) == value for key, value in wanted.items()):
            return stats
        raise SystemExit(f"{out}: holds another tree ({stats.get('lidar')}, seed {stats.get('seed')}); "
                         "give another --work")
    return generate(out, scenes, frames, seed=seed, layout="kitti", workers=workers, preview=False, lidar=lidar,
                    lidar_height_m=height_m)


def score(methods: dict, val_dir: Path) -> dict:
    """``{method: (rmse_mm, mae_mm)}`` with the devkit protocol on ``val_dir``."""
    samples, _ = index_val_selection(val_dir, layout="folder")
    results = {}
    for name, complete in methods.items():
        metrics = evaluate_completion(complete, samples).metrics
        results[name] = (metrics["rmse_mm"], metrics["mae_mm"])
    return results


def table(lidars: list, stats: dict, results: dict, models: list) -> str:
    """The markdown table: one row per sensor; its scan, each method's RMSE / MAE and each model's
    ratio to the best classical fill (RMSE and MAE each against its own best)."""
    methods = list(results[lidars[0]])
    header = (["sensor", "beams", "scan lines in the crop", "input / GT coverage %"] + methods
              + [f"{model} / best classical" for model in models])
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for name in lidars:
        row = results[name]
        cells = [f"`{name}`", str(LIDARS[name].n_beams), f"{stats[name]['visible_scan_lines']:.1f}",
                 f"{stats[name]['velodyne_coverage_pct']:.2f} / {stats[name]['gt_coverage_pct']:.2f}"]
        cells += ["{:.0f} / {:.0f}".format(*row[method]) for method in methods]
        best = [min(row[b][k] for b in BASELINES) for k in (0, 1)]
        for model in models:
            cells.append(" / ".join(f"{row[model][k] / best[k]:.2f}" if best[k] > 0 else "n/a" for k in (0, 1)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    by_beams = sorted(LIDARS, key=lambda name: LIDARS[name].n_beams)
    parser.add_argument("--lidars", default=",".join(by_beams), help=f"comma-separated, of {', '.join(by_beams)}")
    parser.add_argument("--lidar-height", type=float, default=LIDAR_HEIGHT_M, help="metres above the road")
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--seed", type=int, default=90000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--weights", action="append", default=None, help="model(s) to score [default weights]")
    parser.add_argument("--no-model", action="store_true", help="classical fills only")
    parser.add_argument("--work", type=Path, default=None, help="keep the trees here [a temporary folder]")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers as JSON")
    args = parser.parse_args()
    lidars = [name.strip() for name in args.lidars.split(",") if name.strip()]
    unknown = [name for name in lidars if name not in LIDARS]
    if unknown or not lidars:
        parser.error(f"--lidars: unknown {unknown}; choose from {', '.join(LIDARS)}")

    methods = {name: (lambda sparses, fill=fill: [fill(s) for s in sparses]) for name, fill in BASELINES.items()}
    models = [] if args.no_model else [str(name or "default") for name in (args.weights or [None])]
    if models:
        from depthcli.inference import load_model

        for name, label in zip(args.weights or [None], models):
            methods[label] = load_model(name, "cpu", "fp32").complete  # as `depthmt eval complete` runs it
    start = time.perf_counter()
    stats, results = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for name in lidars:
            out = work / name
            stats[name] = make_tree(out, name, args.lidar_height, args.scenes, args.frames, args.seed, args.workers)
            results[name] = score(methods, out / VAL_DIR)
        n_frames = len(list((work / lidars[0] / VAL_DIR / "groundtruth_depth").glob("*.png")))
    print(f"RMSE / MAE mm, devkit protocol; `depthmt synth T --layout kitti --scenes {args.scenes} --frames "
          f"{args.frames} --seed {args.seed} --lidar NAME` (LiDAR {args.lidar_height:g} m above the road), "
          f"{VAL_DIR} ({n_frames} frames); "
          f"{time.perf_counter() - start:.0f} s\n")
    print(table(lidars, stats, results, models))
    if args.json:
        args.json.write_text(json.dumps({"stats": stats, "results": results}, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main_reporting_errors(main)
