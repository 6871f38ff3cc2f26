"""Score models and the classical baselines on the shared real KITTI frames, as markdown tables.

    python benchmarks/realval.py                                  # default weights + every baseline
    python benchmarks/realval.py --weights a.pt --weights b.pt    # several models side by side
    python benchmarks/realval.py --no-baselines --weights run/final.pt --json out.json
    python benchmarks/realval.py --frames test_000000,train_000003   # only these frames (e.g. those not fitted)

Builds the completion and estimation sets with ``../shared/realval/build.py`` into a temporary
folder (or uses ``--sets DIR`` built before), then scores with the same code as
``depthmt eval complete --val-dir`` (devkit protocol: RMSE / MAE in mm on the held-out returns)
and ``depthmt eval estimate`` (Eigen protocol, velodyne ground truth, Garg crop, no median
scaling). Also prints, per model, the median |output - input| at the input returns of the
completion sets ("kept", mm) with ``keep_input=False``: how well DG itself respects the
measurements it was given (``depthmt complete`` keeps them in its output by default).
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from depthcli.baselines import BASELINES
from depthcli.data import index_val_selection
from depthcli.eigen import index_eigen, read_eigen_list
from depthcli.errors import main_reporting_errors
from depthcli.evaluate import evaluate_completion, evaluate_estimation, ground_plane_estimator, mean_depth_estimator

PROTOCOLS = ("rings_even_odd", "rings_1of4", "rand50", "rand20")
REALVAL = Path(__file__).resolve().parents[1].parent / "shared" / "realval"
#: the constant baseline: the mean depth of the synthetic training set (docs/model-card)
MEAN_DEPTH_M = 16.95


def build_sets(realval: Path, out: Path) -> Path:
    subprocess.run([sys.executable, str(realval / "build.py"), str(out)], check=True, stdout=subprocess.DEVNULL)
    return out


def recording_kept_error(predictor, errors: list):
    """``complete`` as ``depthmt complete`` runs it, also appending DG's own |output - input| at the
    input returns (``keep_input=False``) to ``errors``: one forward pass serves both figures."""
    def complete(sparses):
        outs = predictor.complete(sparses, keep_input=False)
        errors.extend(np.abs(out - sparse)[sparse > 0] for sparse, out in zip(sparses, outs))
        return [np.where(sparse > 0, sparse, out) for sparse, out in zip(sparses, outs)]
    return complete


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--realval", type=Path, default=REALVAL, help="the shared realval folder")
    parser.add_argument("--sets", type=Path, default=None, help="sets already built by build.py")
    parser.add_argument("--weights", action="append", default=None, help="model(s) to score [default weights]")
    parser.add_argument("--no-baselines", action="store_true")
    parser.add_argument("--no-default", action="store_true", help="without --weights: score no model")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--frames", default=None, metavar="NAME,...",
                        help="score only these frames (realval names such as test_000000) [all 11]")
    args = parser.parse_args()

    from depthcli.inference import load_model

    with tempfile.TemporaryDirectory() as tmp:
        sets = args.sets or build_sets(args.realval, Path(tmp) / "sets")
        names = sorted(p.stem for p in (sets / "estimation" / "rgb").glob("*.png"))  # the order of split.txt
        chosen = set(args.frames.split(",")) if args.frames else set(names)
        if chosen - set(names):
            parser.error(f"--frames: no such frame(s) {sorted(chosen - set(names))}; the frames are {names}")
        n_frames = len(chosen)

        def completion_samples(protocol):
            samples, _ = index_val_selection(sets / "completion" / protocol, layout="folder")
            return [s for s in samples if s.rgb.name.split("_image_")[0] in chosen]

        items, _ = index_eigen(read_eigen_list(sets / "estimation" / "split.txt"), sets / "estimation" / "kitti_raw")
        items = [item for item, name in zip(items, names) if name in chosen]
        weights = args.weights or ([] if args.no_default else [None])
        methods: dict[str, tuple] = {}
        if not args.no_baselines:
            for name, fill in BASELINES.items():
                methods[name] = (lambda sparses, fill=fill: [fill(s) for s in sparses], None)
        uncapped = {}  # the networks' answer without the road ceiling, estimation only
        for name in weights:
            predictor = load_model(name, "cpu", "fp32")
            methods[str(name or "default")] = (predictor, predictor.estimate)
            uncapped[f"{name or 'default'}, no road ceiling"] = functools.partial(predictor.estimate, road_ceiling=False)
        results: dict[str, dict] = {}
        for method, (complete, estimate) in methods.items():
            row = results.setdefault(method, {})
            for protocol in PROTOCOLS:
                samples = completion_samples(protocol)
                errors: list = []
                fill = recording_kept_error(complete, errors) if estimate is not None else complete
                metrics = evaluate_completion(fill, samples, split=protocol).metrics
                row[protocol] = {"rmse_mm": metrics["rmse_mm"], "mae_mm": metrics["mae_mm"]}
                if errors:
                    row[protocol]["kept_mm"] = float(np.median(np.concatenate(errors)) * 1000.0)
            if estimate is not None:
                row["estimation"] = evaluate_estimation(estimate, items, sets / "estimation" / "kitti_raw").metrics
        for method, estimate in uncapped.items():
            results[method] = {"estimation": evaluate_estimation(estimate, items, sets / "estimation" / "kitti_raw").metrics}
        constant = evaluate_estimation(mean_depth_estimator(MEAN_DEPTH_M), items, sets / "estimation" / "kitti_raw")
        results[f"constant {MEAN_DEPTH_M} m"] = {"estimation": constant.metrics}
        road = evaluate_estimation(ground_plane_estimator(MEAN_DEPTH_M), items, sets / "estimation" / "kitti_raw")
        results[f"flat road, capped at {MEAN_DEPTH_M} m"] = {"estimation": road.metrics}

    print(f"Completion, RMSE / MAE mm on held-out returns ({n_frames} real frames)\n")
    print("| method | " + " | ".join(PROTOCOLS) + " |")
    print("|---|" + "---|" * len(PROTOCOLS))
    for method, row in results.items():
        if PROTOCOLS[0] in row:
            cells = [f"{row[p]['rmse_mm']:.0f} / {row[p]['mae_mm']:.0f}" for p in PROTOCOLS]
            print(f"| {method} | " + " | ".join(cells) + " |")
    kept = {m: r for m, r in results.items() if "kept_mm" in r.get(PROTOCOLS[0], {})}
    if kept:
        print("\nMedian |DG output - input| at the input returns (keep_input=False), mm\n")
        print("| method | " + " | ".join(PROTOCOLS) + " |")
        print("|---|" + "---|" * len(PROTOCOLS))
        for method, row in kept.items():
            print(f"| {method} | " + " | ".join(f"{row[p]['kept_mm']:.0f}" for p in PROTOCOLS) + " |")
    print("\nEstimation, Eigen protocol (velodyne gt, Garg crop, no median scaling)\n")
    print("| method | Abs Rel | Sq Rel | RMSE | RMSE log | d1 | d2 | d3 |")
    print("|---|---|---|---|---|---|---|---|")
    for method, row in results.items():
        if "estimation" in row:
            m = row["estimation"]
            print(f"| {method} | {m['abs_rel']:.3f} | {m['sq_rel']:.3f} | {m['rmse']:.3f} | {m['rmse_log']:.3f} | "
                  f"{m['delta1']:.3f} | {m['delta2']:.3f} | {m['delta3']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main_reporting_errors(main)
