"""``depthmt eval estimate`` (Eigen split) and ``depthmt eval complete`` (KITTI devkit protocol)."""

from __future__ import annotations

import functools
import json
import math
import sys
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.markup import escape
from rich.table import Table

from ..atomic import atomic_write
from ..sensors import CAMERA_HEIGHT_M
from .common import EXIT_USAGE, check_output_file, console, fail, handle_errors

#: wide enough for the 10-column completion table when stdout is a file or a pipe (rich would use 80)
TABLE_WIDTH = 160


def _stdout() -> Console:
    return Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else TABLE_WIDTH)

ESTIMATION_COLUMNS = (("abs_rel", "Abs Rel"), ("sq_rel", "Sq Rel"), ("rmse", "RMSE"), ("rmse_log", "RMSE log"),
                      ("delta1", "δ < 1.25"), ("delta2", "δ < 1.25²"), ("delta3", "δ < 1.25³"))
COMPLETION_COLUMNS = (("rmse_mm", "RMSE [mm]"), ("mae_mm", "MAE [mm]"), ("irmse_per_km", "iRMSE [1/km]"),
                      ("imae_per_km", "iMAE [1/km]"), ("log_mae", "log MAE"), ("log_rmse", "log RMSE"),
                      ("silog_x100", "SILog [x100]"), ("abs_rel_pct", "abs rel [%]"), ("sq_rel_pct", "sq rel [%]"))
#: ``depthmt eval complete --baseline``; the fills live in depthcli.baselines (imported lazily: numpy/scipy)
BASELINE_NAMES = ("nearest", "linear", "rowcol", "ipbasic")


def _fmt(value: float, digits: int) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _print_result(title: str, method: str, result, columns, digits: int, json_path: Path | None) -> None:
    stdout = _stdout()
    stdout.print(f"[bold]{title}[/bold]")
    for key, value in result.protocol.items():
        stdout.print(escape(f"  {key}: {value}"))
    stdout.print(f"  scored frames: {result.frames}" + (f" ({result.skipped} without valid ground truth)"
                                                       if result.skipped else ""))
    table = Table(show_lines=False)
    table.add_column("Method")
    for _, header in columns:
        table.add_column(escape(header), justify="right")
    table.add_row(escape(method), *(_fmt(result.metrics[key], digits) for key, _ in columns))
    stdout.print(table)
    if json_path is not None:
        payload = {"method": method, **result.to_dict()}
        try:
            json_path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(json_path, (json.dumps(payload, indent=2, allow_nan=False, default=str) + "\n").encode(),
                         overwrite=True)
        except OSError as exc:
            fail(f"{json_path}: cannot write the JSON result ({exc.strerror or exc}); choose another --json", EXIT_USAGE)
        console.print(f"wrote {json_path}")


def _progress(quiet: bool) -> Progress:
    return Progress(TextColumn("[bold]eval"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    console=console, disable=quiet)


def _clean(metrics: dict) -> dict:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()}


@click.group("eval")
def eval_group() -> None:
    """Score depth maps with the papers' protocols (prints the protocol with the numbers)."""


@eval_group.command("estimate")
@click.option("--weights", default=None, metavar="NAME|PATH", help="Model to score [default: the manifest's default].")
@click.option("--baseline", type=click.Choice(["mean", "ground"]), default=None,
              help="Score a baseline instead: mean = every pixel at --mean-depth; ground = a flat road seen by "
                   "KITTI's camera (--camera-height high), capped at --mean-depth (image content unused).")
@click.option("--mean-depth", type=float, default=None, metavar="M",
              help="Depth in metres for --baseline mean, the cap of --baseline ground.")
@click.option("--protocol", type=click.Choice(["eigen", "eigen_benchmark"]), default="eigen", show_default=True,
              help="eigen: velodyne ground truth, 1e-3 < gt < 80 m, Garg crop; eigen_benchmark (monodepth2): annotated "
                   "ground truth, gt > 0, no crop, no gt cap. Predictions are clamped to [1e-3, 80] m in both.")
@click.option("--split-file", type=click.Path(path_type=Path),
              help="Eigen test list (697 lines like '2011_09_26/2011_09_26_drive_0002_sync 0000000069 l').")
@click.option("--gt-source", type=click.Choice(["velodyne", "annotated"]), default=None,
              help="Ground truth: project raw scans (697 frames) or KITTI annotated depth (652) [default: the protocol's].")
@click.option("--kitti-raw-root", type=click.Path(path_type=Path), help="KITTI raw root [$DEPTHMT_KITTI_RAW_ROOT].")
@click.option("--kitti-root", type=click.Path(path_type=Path), help="KITTI depth root, for annotated ground truth [$DEPTHMT_KITTI_ROOT].")
@click.option("--roots", "data_config", type=click.Path(path_type=Path), help="JSON file with the dataset roots (as for depthmt train --roots).")
@click.option("--pred", "pred_dir", type=click.Path(path_type=Path), default=None,
              help="Score a folder of KITTI 16-bit PNG depth predictions (any tool's) instead, with --gt.")
@click.option("--gt", "gt_dir", type=click.Path(path_type=Path), default=None,
              help="Folder of ground-truth KITTI 16-bit PNGs for --pred, paired by file name.")
@click.option("--crop", type=click.Choice(["garg", "eigen", "none"]), default=None,
              help="Evaluation crop [default: the protocol's: garg for eigen, none for eigen_benchmark].")
@click.option("--median-scaling", is_flag=True, help="Per-image median scaling (for relative-depth models; off for metric ones).")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Score only the first N frames (quick checks).")
@click.option("--calib-fx", is_flag=True,
              help="Give the model each frame's calibrated focal length (P_rect_0c of its date), as "
                   "'depthmt estimate --fx' does: for cameras other than KITTI's.")
@click.option("--camera-height", type=float, default=CAMERA_HEIGHT_M, show_default=True, metavar="M",
              help="The camera's height above the road, metres: the model's depths scaled by M / 1.65 and its "
                   "road ceiling (as 'depthmt estimate').")
@click.option("--road-ceiling/--no-road-ceiling", default=True, show_default=True,
              help="Score the model with its depth capped at 1.1 x a flat road's below the horizon, as "
                   "'depthmt estimate' answers (--no-road-ceiling: the networks' answer).")
@click.option("--device", default="auto", show_default=True)
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="fp32", show_default=True)
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None, help="Also write the result as JSON.")
@click.option("-q", "--quiet", is_flag=True)
@handle_errors
def estimate_cmd(weights, baseline, mean_depth, protocol, split_file, gt_source, kitti_raw_root, kitti_root,
                 data_config, pred_dir, gt_dir, crop, median_scaling, limit, calib_fx, camera_height, road_ceiling,
                 device, precision, json_path, quiet) -> None:
    """Monocular depth: the 7 metrics of the paper's Table 1, on the Eigen split or on folders of PNGs."""
    from ..evaluate import (evaluate_estimation, ground_plane_estimator, mean_depth_estimator, require_scored,
                            score_estimation_folders)
    from ..metrics import ESTIMATION_PROTOCOLS
    from ..road import check_camera_height

    title = "Monocular depth estimation"
    check_camera_height(camera_height)
    if json_path is not None:
        check_output_file(json_path, "--json")
    if gt_dir is not None and str(gt_dir) in ("velodyne", "annotated") and not gt_dir.exists():
        fail(f"--gt takes a ground-truth folder now; for the ground-truth source use --gt-source {gt_dir}", EXIT_USAGE)
    if pred_dir is not None or gt_dir is not None:
        if pred_dir is None or gt_dir is None:
            fail("--pred and --gt go together: a folder of predictions and one of ground truth", EXIT_USAGE)
        with _progress(quiet) as progress:
            task = progress.add_task("eval", total=None)
            result = score_estimation_folders(pred_dir, gt_dir, crop, median_scaling, protocol,
                                              lambda done, total: progress.update(task, completed=done, total=total))
        result = require_scored(result, f"{pred_dir} vs {gt_dir}")
        result.metrics = _clean(result.metrics)
        _print_result(title, str(pred_dir), result, ESTIMATION_COLUMNS, 3, json_path)
        return
    if split_file is None:
        fail("give --split-file (an Eigen-style list, with --kitti-raw-root) or --pred DIR --gt DIR", EXIT_USAGE)
    if calib_fx and baseline is not None:
        fail("--calib-fx is for models (the flat road and the mean ignore the camera); drop one of them", EXIT_USAGE)
    from ..data import resolve_roots
    from ..eigen import index_eigen, read_eigen_list

    gt_source = gt_source or ESTIMATION_PROTOCOLS[protocol].gt_source
    roots = resolve_roots(kitti_root, kitti_raw_root, None, data_config)
    frames = read_eigen_list(split_file)
    items, report = index_eigen(frames, roots.kitti_raw_root, gt_source, roots.kitti_root)
    console.print(f"data: {report.summary()}")
    items = items[:limit] if limit else items
    if baseline is not None and (mean_depth is None or mean_depth <= 0):
        fail(f"--baseline {baseline} needs --mean-depth M (the train-set mean depth in metres, > 0)", EXIT_USAGE)
    if baseline == "mean":
        method, estimate = f"Train set mean ({mean_depth:g} m)", mean_depth_estimator(mean_depth)
    elif baseline == "ground":
        method = f"Flat road, capped at {mean_depth:g} m" + ("" if camera_height == CAMERA_HEIGHT_M else
                                                               f", camera {camera_height:g} m high")
        estimate = ground_plane_estimator(mean_depth, camera_height)
    else:
        from ..inference import load_model

        predictor = load_model(weights, device, precision)
        method = str(weights or "default weights") + ("" if road_ceiling else ", no road ceiling")
        method += "" if camera_height == CAMERA_HEIGHT_M else f", camera {camera_height:g} m high"
        estimate = functools.partial(predictor.estimate, camera_height=camera_height, road_ceiling=road_ceiling)
    with _progress(quiet) as progress:
        task = progress.add_task("eval", total=len(items))
        result = evaluate_estimation(estimate, items, roots.kitti_raw_root, crop, median_scaling, protocol,
                                     lambda done, total: progress.update(task, completed=done), calib_fx)
    result = require_scored(result, str(split_file))
    result.metrics = _clean(result.metrics)
    _print_result(title, method, result, ESTIMATION_COLUMNS, 3, json_path)


@eval_group.command("complete")
@click.option("--weights", default=None, metavar="NAME|PATH", help="Model to score [default: the manifest's default].")
@click.option("--baseline", type=click.Choice(BASELINE_NAMES), default=None,
              help="Score a classical completion of the LiDAR input instead of a model: nearest return, linear "
                   "(Delaunay; needs scipy), rowcol (separable row/column interpolation) or ipbasic (Ku et al. 2018).")
@click.option("--kitti-root", type=click.Path(path_type=Path),
              help="KITTI depth root holding depth_selection/val_selection_cropped [$DEPTHMT_KITTI_ROOT].")
@click.option("--val-dir", type=click.Path(path_type=Path), default=None,
              help="A folder in the val_selection_cropped layout itself (image/, velodyne_raw/, groundtruth_depth/), "
                   "e.g. a realval completion set; instead of --kitti-root.")
@click.option("--roots", "data_config", type=click.Path(path_type=Path), help="JSON file with the dataset roots (as for depthmt train --roots).")
@click.option("--pred", "pred_dir", type=click.Path(path_type=Path), default=None,
              help="Score a folder of KITTI 16-bit PNG predictions instead (with --gt).")
@click.option("--gt", "gt_dir", type=click.Path(path_type=Path), default=None, help="Ground-truth folder for --pred.")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Score only the first N frames.")
@click.option("--bracket/--no-bracket", default=None,
              help="Score the model as 'depthmt complete --bracket' / '--no-bracket' runs it [default: as "
                   "'depthmt complete' does: the row brackets where the input is not a scan's rings, the column "
                   "brackets where it is].")
@click.option("--device", default="auto", show_default=True)
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="fp32", show_default=True)
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None, help="Also write the result as JSON.")
@click.option("-q", "--quiet", is_flag=True)
@handle_errors
def complete_cmd(weights, baseline, kitti_root, val_dir, data_config, pred_dir, gt_dir, limit, bracket, device,
                 precision, json_path, quiet) -> None:
    """Depth completion with the KITTI devkit protocol (the paper's Table 2, plus the devkit's other metrics)."""
    from ..baselines import BASELINES
    from ..data import index_val_selection, resolve_roots
    from ..evaluate import evaluate_completion, require_scored, score_folders

    if json_path is not None:
        check_output_file(json_path, "--json")
    if bracket is not None and (baseline is not None or pred_dir is not None):
        fail("--bracket applies to a model's completion: not with --baseline or --pred", EXIT_USAGE)

    with _progress(quiet) as progress:
        task = progress.add_task("eval", total=None)

        def step(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        if pred_dir is not None or gt_dir is not None:
            if pred_dir is None or gt_dir is None:
                fail("--pred and --gt go together: a folder of predictions and one of ground truth", EXIT_USAGE)
            method, result = str(pred_dir), score_folders(pred_dir, gt_dir, step)
            where = f"{pred_dir} vs {gt_dir}"
        else:
            if val_dir is not None:
                samples, report = index_val_selection(val_dir, layout="folder")
            else:
                samples, report = index_val_selection(resolve_roots(kitti_root, None, None, data_config).kitti_root)
            console.print(f"data: {report.summary()}")
            if not samples:
                fail(f"nothing to score: {report.summary()}", EXIT_USAGE)
            samples, where = (samples[:limit] if limit else samples), str(report.root)
            if baseline is not None:
                fill = BASELINES[baseline]
                method, complete = f"{baseline} interpolation of the LiDAR input", lambda sparses: [fill(s) for s in sparses]
            else:
                from ..inference import load_model

                predictor = load_model(weights, device, precision)
                if not predictor.can_complete:
                    fail("these weights are a single-network ('single' arch) model without DG; they cannot complete",
                         EXIT_USAGE)
                method = str(weights or "default weights") + {None: "", True: ", --bracket", False: ", --no-bracket"}[bracket]
                complete = functools.partial(predictor.complete, bracket=bracket)
            result = evaluate_completion(complete, samples, step)
    result = require_scored(result, where)
    result.metrics = _clean(result.metrics)
    _print_result("Depth completion (KITTI devkit protocol)", method, result, COMPLETION_COLUMNS, 3, json_path)
