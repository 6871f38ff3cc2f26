"""``depthmt train-dg``: fit DG to raw LiDAR scans alone (self-supervised, held-out rings / points)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..train.scan_config import (DENSE_TARGETS, FILL_CHOICES, SCAN_LOSSES, TRAINED_DG_INPUTS, WHOLE_SCAN_CHOICES,
                                 defaults)
from .common import console, handle_errors, run_config
from .train_cmd import _crop

#: without a terminal (output to a log file) a line every this many steps replaces the progress bar
LOG_LINE_EVERY = 250
_DEFAULTS = defaults()


def _ints(value: str) -> tuple[int, ...]:
    try:
        steps = tuple(int(v) for v in value.split(",") if v.strip())
    except ValueError:
        steps = ()
    if not steps or min(steps) < 1:
        raise click.BadParameter(f"'{value}': give comma-separated ring steps >= 1, e.g. 1,2,4")
    return steps


def _joined(values: tuple, sep: str) -> str:
    return sep.join(str(v) for v in values)


#: click parameter -> (ScanConfig field, conversion of the flag's value); the others keep their name and value
_TO_FIELD = {"crop": ("crop_hw", _crop), "ring_steps": ("ring_steps", _ints)}


@click.command("train-dg")
@click.option("--scans", "raw_roots", type=click.Path(path_type=Path, exists=True, file_okay=False), required=True,
              multiple=True, metavar="RAW_ROOT",
              help="KITTI raw layout: <date>/<drive>_sync/velodyne_points/data/*.bin + <date>/calib_*.txt; repeatable.")
@click.option("--annotated", type=click.Path(path_type=Path, exists=True, file_okay=False), multiple=True,
              metavar="KITTI_ROOT", help="KITTI depth-completion root(s) with data_depth_annotated/: frames that have "
                                         "it also train on a random 5-50 % of it as a denser input (and, with --annotated-target, "
                                         "on it as their scan splits' target); repeatable.")
@click.option("--out", type=click.Path(path_type=Path), default=None, metavar="RUN_DIR",
              help="Run folder: scan_config.json, log.jsonl, ckpt.pt, final.pt (+ .sha256) [required unless the "
                   "--config file has 'out'].")
@click.option("--config", "config_file", type=click.Path(path_type=Path, exists=True, dir_okay=False), metavar="FILE",
              help="JSON of train-dg options (ScanConfig fields, e.g. a run's scan_config.json); the flags given on "
                   "the command line override it. Options without a flag are set here.")
@click.option("--weights", default=None, metavar="NAME|PATH",
              help="Starting weights: SG is copied, DG continues if it is a fill-input DG [default: the default].")
@click.option("--steps", type=click.IntRange(min=1), default=_DEFAULTS["steps"], show_default=True)
@click.option("-b", "--batch-size", type=click.IntRange(min=1), default=_DEFAULTS["batch_size"], show_default=True)
@click.option("--lr", type=float, default=_DEFAULTS["lr"], show_default=True, help="Adam learning rate (cosine to 0).")
@click.option("--crop", default=_joined(_DEFAULTS["crop_hw"], "x"), show_default=True, metavar="HxW",
              help="Random crop from the scan's lower band.")
@click.option("--ring-steps", default=_joined(_DEFAULTS["ring_steps"], ","), show_default=True, metavar="K,...",
              help="Input = every k-th ring of the scan, k drawn from these (your sensor's rings: 2,4 for a 32-beam one).")
@click.option("--dg-input", type=click.Choice(TRAINED_DG_INPUTS), default=_DEFAULTS["dg_input"],
              help="DG design (default: that of --weights; fill for the paper's DG): fill (residual on the "
                   "pyramid fill) or snap (fill plus the row and column line fills, and DG may take a line fill as "
                   "it is; a fill DG grows into one that answers about the same).")
@click.option("--loss", type=click.Choice(SCAN_LOSSES), default=_DEFAULTS["loss"], show_default=True,
              help="On the held-out returns: their MAE + RMSE (the two figures completion is judged by), or L1 alone.")
@click.option("--dense-target", type=click.Choice(DENSE_TARGETS), default=_DEFAULTS["dense_target"], show_default=True,
              help="On SG's output: learn the scan's returns (DG corrects SG: estimate changes) or the input "
                   "itself (estimate stays SG's answer).")
@click.option("--annotated-target", type=click.FloatRange(0, 1), default=_DEFAULTS["annotated_target"],
              show_default=True,
              help="Share of the scan splits of frames with --annotated depth that are scored on it at every pixel "
                   "the input does not measure (between the rings too), not on the held-out returns alone. "
                   "With synthetic annotated depth it cost accuracy on real scans (docs/training.md).")
@click.option("--fill-choice", type=click.Choice([c for c in FILL_CHOICES if c]), default=None,
              help="Train only one of DG's learned per-pixel choices among its answer and the classical fills (DG "
                   "itself unchanged). denser: on depth denser than a scan (needs --annotated; each sample a random "
                   "5-50 % of a frame's annotated depth in, the rest the target; --val-dir folders are then scored "
                   "with 25 % of their ground truth in); rings: on random subsets of a scan (each sample a random "
                   "10-70 % of a scan's returns in, the held-out returns the target); coarse: on whole scans of a "
                   "LiDAR whose returns lie pixels apart along its rings, as a VLP-16's (needs --annotated; each "
                   "sample a frame's whole scan in, after the column brackets, its annotated depth the target); fine: "
                   "the same on whole scans of a LiDAR whose rings lie a few rows apart, as a 128-beam one's.")
@click.option("--val-dir", "val_dirs", type=click.Path(path_type=Path, exists=True, file_okay=False), multiple=True,
              help="Folders in the val_selection_cropped layout to score (RMSE / MAE mm) during training; repeatable.")
@click.option("--val-every", type=click.IntRange(min=1), default=_DEFAULTS["val_every"], show_default=True)
@click.option("--seed", type=int, default=_DEFAULTS["seed"], show_default=True)
@click.option("--device", default="auto", show_default=True)
@click.option("--resume", default=None, metavar="PATH|auto", help="Continue from a checkpoint (auto: RUN_DIR/ckpt.pt if any).")
@click.option("--overwrite", is_flag=True,
              help="Start afresh in a RUN_DIR that holds a run, deleting its files (without it, such a folder is "
                   "refused unless resumed).")
@click.option("-q", "--quiet", is_flag=True)
@handle_errors
def train_dg_cmd(raw_roots, annotated, out, config_file, weights, val_dirs, device, resume, overwrite, quiet,
                 **flags) -> None:
    """Fit DG to a LiDAR's own scans, no ground truth needed.

    Each step splits a scan into input rings / points and the held-out rest, and trains DG to
    predict the held-out returns. The result (RUN_DIR/final.pt) keeps the starting weights' SG.
    RUN_DIR is laid out as `depthmt train`'s: the options (scan_config.json), log.jsonl and
    ckpt.pt, which --resume auto continues exactly.

    \b
      depthmt train-dg --scans my_raw/ --out runs/dg --ring-steps 2,4 --steps 3000
      depthmt train-dg --scans my_raw/ --out runs/dg --resume auto     continue a run
      depthmt train-dg --scans T/kitti_raw --annotated T/kitti --weights W --fill-choice denser --out runs/choice
      depthmt train-dg --scans V/kitti_raw --annotated V/kitti --fill-choice coarse --out runs/vlp   (V: a VLP-16 tree)
      depthmt train-dg --scans O/kitti_raw --annotated O/kitti --fill-choice fine --out runs/os1     (O: an OS1-128 tree)
      depthmt complete my_scans/ -o dense/ --weights runs/dg/final.pt
    """
    from ..train.scan_config import ScanConfig

    cfg = run_config(ScanConfig, config_file, out, flags, _TO_FIELD)  # checked before torch loads
    if cfg.fill_choice in ("denser",) + WHOLE_SCAN_CHOICES and not annotated:
        raise click.UsageError(f"--fill-choice {cfg.fill_choice} trains on annotated depth: give --annotated "
                               "KITTI_ROOT (a depth-completion root with data_depth_annotated/)")
    from ..train.scans import train_dg_on_scans

    progress = Progress(TextColumn("[bold]train-dg"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeRemainingColumn(), console=console, disable=quiet)
    task = progress.add_task("train-dg", total=cfg.steps, info="")

    def on_event(kind: str, payload: dict) -> None:
        if kind == "start":
            console.print(f"data: {payload['scans']} scans ({payload['annotated']} with annotated depth); "
                          f"starting from {payload['init']}; device {payload['device']}"
                          + (f"; resumed at step {payload['start_step']}" if payload["start_step"] else ""))
            progress.update(task, completed=payload["start_step"])
        elif kind == "step":
            progress.update(task, completed=payload["step"], info=f"loss {payload['loss']:.3f} m")
            if not console.is_terminal and not quiet and payload["step"] % LOG_LINE_EVERY == 0:  # a log file: no bar
                console.print(f"step {payload['step']}/{cfg.steps}: loss {payload['loss']:.3f} m, "
                              f"{payload['seconds_per_step']:.2f} s/step")
        elif kind == "val":
            console.print(f"val step {payload['step']}: " + "; ".join(
                f"{name} RMSE {m['rmse_mm']:.0f} / MAE {m['mae_mm']:.0f} mm" for name, m in payload["val"].items()))
        elif kind == "interrupted":
            console.print(f"interrupted at step {payload['step']}: checkpoint saved in {payload['path']}; "
                          "continue with --resume auto")
        elif kind == "done":
            console.print(f"done: {payload['final']} (+ .sha256)")

    from ..inference import reuse_freed_memory

    reuse_freed_memory()  # this command owns the process: each step's tensors reuse the last one's memory
    with progress:
        train_dg_on_scans(cfg, raw_roots, weights, tuple(val_dirs), device, on_event, tuple(annotated), resume,
                          overwrite)
