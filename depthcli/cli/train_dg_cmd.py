"""``depthmt train-dg``: fit DG to raw LiDAR scans alone (self-supervised, held-out rings / points)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from .common import console, handle_errors
from .train_cmd import _crop

#: without a terminal (output to a log file) a line every this many steps replaces the progress bar
LOG_LINE_EVERY = 250


def _ints(value: str) -> tuple[int, ...]:
    try:
        steps = tuple(int(v) for v in value.split(",") if v.strip())
    except ValueError:
        steps = ()
    if not steps or min(steps) < 1:
        raise click.BadParameter(f"'{value}': give comma-separated ring steps >= 1, e.g. 1,2,4")
    return steps


@click.command("train-dg")
@click.option("--scans", "raw_roots", type=click.Path(path_type=Path, exists=True, file_okay=False), required=True,
              multiple=True, metavar="RAW_ROOT",
              help="KITTI raw layout: <date>/<drive>_sync/velodyne_points/data/*.bin + <date>/calib_*.txt; repeatable.")
@click.option("--annotated", type=click.Path(path_type=Path, exists=True, file_okay=False), multiple=True,
              metavar="KITTI_ROOT", help="KITTI depth-completion root(s) with data_depth_annotated/: frames that have "
                                         "it also train on a random 5-50 % of it as a denser input (and, with --annotated-target, "
                                         "on it as their scan splits' target); repeatable.")
@click.option("--out", type=click.Path(path_type=Path), required=True, metavar="RUN_DIR", help="Run folder (final.pt).")
@click.option("--weights", default=None, metavar="NAME|PATH",
              help="Starting weights: SG is copied, DG continues if it is a fill-input DG [default: the default].")
@click.option("--steps", type=click.IntRange(min=1), default=2000, show_default=True)
@click.option("-b", "--batch-size", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--lr", type=float, default=1e-3, show_default=True, help="Adam learning rate (cosine to 0).")
@click.option("--crop", default="256x512", show_default=True, metavar="HxW", help="Random crop from the scan's lower band.")
@click.option("--ring-steps", default="1,2,2,4,4,8", show_default=True, metavar="K,...",
              help="Input = every k-th ring of the scan, k drawn from these (your sensor's rings: 2,4 for a 32-beam one).")
@click.option("--dg-input", type=click.Choice(["fill", "lines", "snap", "gate"]), default=None,
              help="DG design (default: that of --weights; fill for the paper's DG): fill (residual on the "
                   "pyramid fill), lines (fill plus the row and column fills; a fill DG starts it exactly), snap "
                   "(lines, and DG may take a line fill as it is) or gate (weighs classical fills per pixel; "
                   "measured worse on real scans, docs/training.md).")
@click.option("--loss", type=click.Choice(["l1+rmse", "l1"]), default="l1+rmse", show_default=True,
              help="On the held-out returns: their MAE + RMSE (the two figures completion is judged by), or L1 alone.")
@click.option("--dense-target", type=click.Choice(["returns", "input"]), default="returns", show_default=True,
              help="On SG's output: learn the scan's returns (DG corrects SG: estimate changes) or the input "
                   "itself (estimate stays SG's answer).")
@click.option("--annotated-target", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Share of the scan splits of frames with --annotated depth that are scored on it at every pixel "
                   "the input does not measure (between the rings too), not on the held-out returns alone. "
                   "With synthetic annotated depth it cost accuracy on real scans (docs/training.md).")
@click.option("--choice-weight", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Snap DG: weight of a cross-entropy that teaches its per-pixel choice of line fill from the "
                   "candidates' own errors at the held-out returns (0 = off).")
@click.option("--val-dir", "val_dirs", type=click.Path(path_type=Path, exists=True, file_okay=False), multiple=True,
              help="Folders in the val_selection_cropped layout to score (RMSE / MAE mm) during training; repeatable.")
@click.option("--val-every", type=click.IntRange(min=1), default=500, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="auto", show_default=True)
@click.option("--overwrite", is_flag=True,
              help="Replace the final.pt of a run in RUN_DIR (without it, a folder holding a run is refused).")
@click.option("-q", "--quiet", is_flag=True)
@handle_errors
def train_dg_cmd(raw_roots, annotated, out, weights, steps, batch_size, lr, crop, ring_steps, dg_input, loss, dense_target,
                 annotated_target, choice_weight, val_dirs, val_every, seed, device, overwrite, quiet) -> None:
    """Fit DG to a LiDAR's own scans, no ground truth needed.

    Each step splits a scan into input rings / points and the held-out rest, and trains DG to
    predict the held-out returns. The result (RUN_DIR/final.pt) keeps the starting weights' SG.

    \b
      depthmt train-dg --scans my_raw/ --out runs/dg --ring-steps 2,4 --steps 3000
      depthmt complete my_scans/ -o dense/ --weights runs/dg/final.pt
    """
    from ..train.run_folder import claim
    from ..train.scans import ScanConfig, train_dg_on_scans

    cfg = ScanConfig(out=str(out), steps=steps, batch_size=batch_size, lr=lr, crop_hw=_crop(crop),
                     ring_steps=_ints(ring_steps), seed=seed, val_every=val_every, dg_input=dg_input,
                     loss=loss, dense_target=dense_target, annotated_target=annotated_target,
                     choice_weight=choice_weight)
    claim(out, resuming=False, overwrite=overwrite)  # a finished run is never replaced unasked
    progress = Progress(TextColumn("[bold]train-dg"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeRemainingColumn(), console=console, disable=quiet)
    task = progress.add_task("train-dg", total=steps, info="")

    def on_event(kind: str, payload: dict) -> None:
        if kind == "start":
            console.print(f"data: {payload['scans']} scans ({payload['annotated']} with annotated depth); "
                          f"starting from {payload['init']}; device {payload['device']}")
        elif kind == "step":
            progress.update(task, completed=payload["step"], info=f"loss {payload['loss']:.3f} m")
            if not console.is_terminal and not quiet and payload["step"] % LOG_LINE_EVERY == 0:  # a log file: no bar
                console.print(f"step {payload['step']}/{steps}: loss {payload['loss']:.3f} m, "
                              f"{payload['seconds'] / payload['step']:.2f} s/step")
        elif kind == "val":
            console.print(f"val step {payload['step']}: " + "; ".join(
                f"{name} RMSE {m['rmse_mm']:.0f} / MAE {m['mae_mm']:.0f} mm" for name, m in payload["val"].items()))
        elif kind == "done":
            console.print(f"done: {payload['final']} (+ .sha256)")

    with progress:
        train_dg_on_scans(cfg, raw_roots, weights, tuple(val_dirs), device, on_event, tuple(annotated))
