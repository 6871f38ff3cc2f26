"""``depthmt train``: SG + DG with the paper's recipe. The loop itself is :func:`depthcli.train.train`."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..train.config import AMP_CHOICES, FREEZE_CHOICES, LOSS_SETS, LR_SCHEDULES, defaults
from .common import EXIT_USAGE, console, fail, handle_errors, run_config, warnings_as_lines


def _crop(value: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"'{value}' is not HxW, e.g. 256x512") from None
    if height < 1 or width < 1:
        raise click.BadParameter(f"'{value}': height and width must be >= 1, e.g. 256x512")
    return height, width


def _model_fields(model_config_file: Path | None) -> dict:
    if model_config_file is None:
        return {}
    try:
        fields = json.loads(model_config_file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        fail(f"{model_config_file}: cannot read model config JSON ({exc})", EXIT_USAGE)
    if not isinstance(fields, dict):
        fail(f"{model_config_file}: model config must be a JSON object of ModelConfig fields", EXIT_USAGE)
    return fields


def _model_config(preset: str, model_config_file: Path | None, arch: str):
    from ..config import PRESETS, ModelConfig

    fields = {**PRESETS[preset].to_dict(), **_model_fields(model_config_file)}
    if arch is not None:
        fields["arch"] = arch
    try:
        return ModelConfig.from_dict(fields)
    except (TypeError, ValueError) as exc:
        fail(f"{model_config_file or 'model config'}: {exc}", EXIT_USAGE)


_DEFAULTS = defaults()
_CROP_DEFAULT = "x".join(str(v) for v in _DEFAULTS["crop_hw"])
#: click parameter -> (TrainConfig field, conversion of the flag's value)
_TO_FIELD = {
    "data_spec": ("data", lambda value: tuple(d.strip() for d in value.split(",") if d.strip())),
    "crop": ("crop_hw", _crop),
    "real_val": ("real_val", str),
    "style_photos": ("style_photos", str),
}


@click.command("train")
@click.option("--out", "out", type=click.Path(path_type=Path), default=None, metavar="RUN_DIR",
              help="Run folder: train_config.json, ckpt.pt, log.jsonl, final.pt (+ .sha256), manifest_entry.json "
                   "[required unless the --config file has 'out'].")
@click.option("--config", "config_file", type=click.Path(path_type=Path, exists=True, dir_okay=False), metavar="FILE",
              help="JSON of training options (TrainConfig fields, e.g. a run's train_config.json); the flags "
                   "given on the command line override it. Options without a flag are set here.")
@click.option("--roots", "roots_file", type=click.Path(path_type=Path), metavar="FILE",
              help="JSON with the dataset roots: kitti_root / kitti_raw_root / vkitti_root.")
@click.option("--kitti-root", type=click.Path(path_type=Path), help="KITTI depth completion root [$DEPTHMT_KITTI_ROOT].")
@click.option("--kitti-raw-root", type=click.Path(path_type=Path), help="KITTI raw root: the RGB of --kitti-root; without --kitti-root, its drives' velodyne_points "
                   "scans (projected with the date's calibration) are the kitti data [$DEPTHMT_KITTI_RAW_ROOT].")
@click.option("--vkitti-root", type=click.Path(path_type=Path), help="Virtual KITTI 1.3.1 or 2 root [$DEPTHMT_VKITTI_ROOT].")
@click.option("--config-preset", type=click.Choice(["tiny", "small", "paper"]), default="small", show_default=True,
              help="Model size.")
@click.option("--model-config", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="JSON of ModelConfig fields, applied over the preset (or over the --weights' own config).")
@click.option("--arch", type=click.Choice(["full", "single"]), default=None,
              help="full = SG -> DG (paper); single = the SN ablation [default: the preset's].")
@click.option("--data", "data_spec", default=",".join(_DEFAULTS["data"]), show_default=True,
              metavar="kitti|vkitti|kitti,vkitti", help="Training domains; 'kitti' alone is the paper's FN/R ablation.")
@click.option("--steps", type=click.IntRange(min=1), default=_DEFAULTS["steps"], show_default=True,
              help="Total optimiser steps.")
@click.option("-b", "--batch-size", type=click.IntRange(min=1), default=_DEFAULTS["batch_size"], show_default=True,
              help="Per process.")
@click.option("--crop", "crop", default=_CROP_DEFAULT, show_default=True, metavar="HxW", help="Random training crop.")
@click.option("--lr", type=float, default=_DEFAULTS["lr"], show_default=True, help="Adam learning rate.")
@click.option("--lr-schedule", type=click.Choice(LR_SCHEDULES), default=_DEFAULTS["lr_schedule"], show_default=True,
              help="constant (paper) or cosine decay from --lr to 0 over --steps.")
@click.option("--losses", type=click.Choice(LOSS_SETS), default=_DEFAULTS["losses"], show_default=True,
              help="Loss ablation: L1 only, L1 + adversarial, or all (+ smoothness).")
@click.option("--w-adv", type=float, default=_DEFAULTS["w_adv"], show_default=True,
              help="Weight of the adversarial terms.")
@click.option("--adv-start", type=click.IntRange(min=0), default=_DEFAULTS["adv_start"], show_default=True,
              metavar="STEP", help="First step with the discriminators and the adversarial term (0 = the paper).")
@click.option("--augment/--no-augment", default=_DEFAULTS["augment"], show_default=True,
              help="Camera (exposure, white balance, noise, blur, JPEG) and LiDAR (dropout, scan-line removal, "
                   "range noise) augmentation for transfer to real sensors; off = the paper's recipe.")
@click.option("--seed", type=int, default=_DEFAULTS["seed"], show_default=True)
@click.option("--device", default=_DEFAULTS["device"], show_default=True, metavar="auto|cpu|cuda|mps")
@click.option("--amp", type=click.Choice(AMP_CHOICES), default=_DEFAULTS["amp"], help="Mixed precision (CUDA only).")
@click.option("--workers", type=click.IntRange(min=0), default=_DEFAULTS["workers"], show_default=True,
              help="Data-loading processes.")
@click.option("--real-val", type=click.Path(path_type=Path, exists=True, dir_okay=False), default=None, metavar="LIST",
              help="Eigen-style list of real frames to validate on at every validation step (e.g. realval's "
                   "estimation/split.txt; their KITTI raw tree in LIST's folder/kitti_raw, or real_val_root in "
                   "--config); never trained on.")
@click.option("--select-by", type=click.Choice(["real_abs_rel", "real_delta1"]), default=None,
              help="Keep RUN_DIR/best.pt: the weights of the validation step best on this real-frame metric.")
@click.option("--weights", default=None, metavar="NAME|PATH",
              help="Start from trained weights (a manifest name such as the default, or a final.pt; sha256-"
                   "verified) instead of random ones; their model config replaces --config-preset.")
@click.option("--freeze", type=click.Choice(FREEZE_CHOICES), default=_DEFAULTS["freeze"], show_default=True,
              help="dg: keep DG fixed, so only SG learns (transfer of estimation; completion stays as it was).")
@click.option("--style-photos", type=click.Path(path_type=Path, exists=True, file_okay=False), default=None,
              metavar="DIR", help="Real photographs (no depth needed): training images take their low-frequency "
                                  "Fourier amplitude (colour, light; style_prob, default 0.5) and their fine detail "
                                  "(detail_prob in --config, default 0), for transfer to real cameras.")
@click.option("--resume", default=None, metavar="PATH|auto", help="Continue from a checkpoint (auto: RUN_DIR/ckpt.pt if any).")
@click.option("--overwrite", is_flag=True,
              help="Start afresh in a RUN_DIR that holds a run, deleting its checkpoints, final.pt, log and config "
                   "first (without it, and without --resume, such a folder is refused).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar; the JSONL log is still written.")
@handle_errors
def train_cmd(out, config_file, roots_file, kitti_root, kitti_raw_root, vkitti_root, config_preset, model_config,
              arch, resume, overwrite, quiet, **flags) -> None:
    """Train SG + DG (paper section 3) on KITTI depth completion and/or Virtual KITTI.

    \b
      depthmt train --data kitti,vkitti --kitti-root K --kitti-raw-root R --vkitti-root V --out runs/a
      depthmt train --config examples/train_default.json --out runs/a ...   options from a file
      depthmt train --out runs/a --resume auto ...            continue a run exactly
      depthmt train --weights small-synth-fill --freeze dg --style-photos PHOTOS ...   fine-tune SG
      torchrun --nproc-per-node 4 -m depthcli train ...       data-parallel (rank 0 logs and saves)

    Loss weights (w_sg, w_dg, w_smooth, dg_sparse_weight), sg_loss, depth_loss, synthetic_ratio, flip,
    on_bad_file, log_every / val_every / ckpt_every, val_frames and Adam's betas are set in the
    --config file; docs/training.md lists every option.
    """
    from ..data import resolve_roots
    from ..train import train

    from ..train import TrainConfig

    cfg = run_config(TrainConfig, config_file, out, flags, _TO_FIELD)
    model_cfg = _model_config(config_preset, model_config, arch)  # refused here, before any work
    out = Path(cfg.out)
    roots = resolve_roots(kitti_root, kitti_raw_root, vkitti_root, roots_file)
    progress = Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeRemainingColumn(), console=console, transient=False,
                        disable=quiet or os.environ.get("RANK", "0") != "0")  # torchrun: rank 0 reports
    task = None

    def on_event(kind: str, payload: dict) -> None:
        nonlocal task
        if kind == "start":
            for line in payload["reports"]:
                console.print(f"data: {line}")
            console.print(f"device: {payload['device']} x {payload['world']} process(es); "
                          f"steps {payload['start_step']} -> {payload['steps']}")
            task = progress.add_task("train", total=payload["steps"], completed=payload["start_step"], info="")
        elif kind == "step":
            losses_text = " ".join(f"{k[5:]} {v:.4f}" for k, v in payload.items() if k.startswith("loss_") and k != "loss_d")
            progress.update(task, completed=payload["step"],
                            info=f"loss {payload['loss']:.3f} ({losses_text}) D {payload['loss_d']:.3f} "
                                 f"{payload['it_per_s']:.2f} it/s")
        elif kind == "val":
            for domain, metrics in payload["val"].items():
                console.print(f"val step {payload['step']} {domain}: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
        elif kind == "done":
            if payload["status"] == "interrupted":
                console.print(f"interrupted at step {payload['step']}: checkpoint saved in {out / 'ckpt.pt'}; "
                              "continue with --resume auto")
            elif payload["final"]:
                console.print(f"done: {payload['final']} (+ .sha256), manifest entry {out / 'manifest_entry.json'}")

    from ..inference import reuse_freed_memory

    reuse_freed_memory()  # this command owns the process: each step's tensors reuse the last one's memory
    # skipped dataset files (--on-bad-file skip) are reported as one line each, also from loader workers
    with progress, warnings_as_lines(lambda message: print(f"warning: {message}", file=sys.stderr)):
        result = train(cfg, model_cfg, roots, resume, on_event,
                       model_overrides=_model_fields(model_config) if cfg.weights else None, overwrite=overwrite)
    if result["status"] == "interrupted":
        sys.exit(130)
