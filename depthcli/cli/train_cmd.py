"""``depthmt train``: SG + DG with the paper's recipe. The loop itself is :func:`depthcli.train.train`."""

from __future__ import annotations

import json
import os
import sys
import warnings
from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from .common import EXIT_USAGE, console, fail, handle_errors


def _crop(value: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"'{value}' is not HxW, e.g. 256x512") from None
    return height, width


def _model_config(preset: str, model_config_file: Path | None, arch: str):
    from ..config import PRESETS, ModelConfig

    fields = PRESETS[preset].to_dict()
    if model_config_file is not None:
        try:
            fields.update(json.loads(model_config_file.read_text(encoding="utf-8")))
        except (OSError, json.JSONDecodeError) as exc:
            fail(f"{model_config_file}: cannot read model config JSON ({exc})", EXIT_USAGE)
    if arch is not None:
        fields["arch"] = arch
    try:
        return ModelConfig.from_dict(fields)
    except (TypeError, ValueError) as exc:
        fail(f"model config: {exc}", EXIT_USAGE)


@click.command("train")
@click.option("--out", "out", type=click.Path(path_type=Path), required=True, metavar="RUN_DIR",
              help="Run folder: ckpt.pt, log.jsonl, final.pt (+ .sha256), manifest_entry.json.")
@click.option("--data", "data_spec", default="kitti,vkitti", show_default=True, metavar="kitti|vkitti|kitti,vkitti",
              help="Training domains; 'kitti' alone is the paper's FN/R ablation.")
@click.option("--kitti-root", type=click.Path(path_type=Path), help="KITTI depth completion root [$DEPTHMT_KITTI_ROOT].")
@click.option("--kitti-raw-root", type=click.Path(path_type=Path), help="KITTI raw root (RGB) [$DEPTHMT_KITTI_RAW_ROOT].")
@click.option("--vkitti-root", type=click.Path(path_type=Path), help="Virtual KITTI 1.3.1 or 2 root [$DEPTHMT_VKITTI_ROOT].")
@click.option("--config", "data_config", type=click.Path(path_type=Path),
              help="JSON with kitti_root / kitti_raw_root / vkitti_root.")
@click.option("--config-preset", type=click.Choice(["tiny", "small", "paper"]), default="small", show_default=True,
              help="Model size.")
@click.option("--model-config", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="JSON of ModelConfig fields, applied over the preset.")
@click.option("--arch", type=click.Choice(["full", "single"]), default=None,
              help="full = SG -> DG (paper); single = the SN ablation [default: the preset's].")
@click.option("--losses", type=click.Choice(["l1", "l1+adv", "all"]), default="all", show_default=True,
              help="Loss ablation: L1 only, L1 + adversarial, or all (+ smoothness).")
@click.option("--sg-loss", type=click.Choice(["returns", "all"]), default="returns", show_default=True,
              help="Where L1(SG(x), y_s) is taken: at scan returns only, or at every pixel (eq. 1 as printed; "
                   "SG then collapses to ~0 output).")
@click.option("--w-sg", type=float, default=150.0, show_default=True, help="Weight of L1(SG(x), y_s).")
@click.option("--w-dg", type=float, default=100.0, show_default=True, help="Weight of masked L1(DG(SG(x)), y_d).")
@click.option("--w-adv", type=float, default=10.0, show_default=True, help="Weight of the adversarial terms.")
@click.option("--adv-start", type=click.IntRange(min=0), default=0, show_default=True, metavar="STEP",
              help="First step with the discriminators and the adversarial term (0 = from the start, the paper).")
@click.option("--w-smooth", type=float, default=1.0, show_default=True, help="Weight of edge-aware smoothness.")
@click.option("--dg-sparse-weight", type=float, default=100.0, show_default=True,
              help="Extra masked L1(DG(y_s), y_d): trains DG on LiDAR-like input directly, for complete "
                   "(0 = paper).")
@click.option("--synthetic-ratio", type=click.FloatRange(0, 1), default=0.5, show_default=True,
              help="Probability that a sample is drawn from Virtual KITTI.")
@click.option("--steps", type=click.IntRange(min=1), default=10000, show_default=True, help="Total optimiser steps.")
@click.option("-b", "--batch-size", type=click.IntRange(min=1), default=4, show_default=True, help="Per process.")
@click.option("--crop", "crop", default="256x512", show_default=True, metavar="HxW", help="Random training crop.")
@click.option("--lr", type=float, default=1e-4, show_default=True, help="Adam learning rate (betas 0.5, 0.999).")
@click.option("--lr-schedule", type=click.Choice(["constant", "cosine"]), default="constant", show_default=True,
              help="constant (paper) or cosine decay from --lr to 0 over --steps.")
@click.option("--no-flip", is_flag=True, help="Disable random horizontal flips.")
@click.option("--on-bad-file", type=click.Choice(["stop", "skip"]), default="stop", show_default=True,
              help="An unreadable dataset file: stop the run naming it, or report it once and train on other frames.")
@click.option("--augment", is_flag=True,
              help="Camera (exposure, white balance, noise, blur, JPEG) and LiDAR (dropout, scan-line removal, "
                   "range noise) augmentation for transfer to real sensors; off = the paper's recipe.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--log-every", type=click.IntRange(min=1), default=10, show_default=True)
@click.option("--val-every", type=click.IntRange(min=1), default=500, show_default=True)
@click.option("--val-frames", type=click.IntRange(min=0), default=20, show_default=True, help="Per domain.")
@click.option("--ckpt-every", type=click.IntRange(min=1), default=500, show_default=True)
@click.option("--resume", default=None, metavar="PATH|auto", help="Continue from a checkpoint (auto: RUN_DIR/ckpt.pt if any).")
@click.option("--device", default="auto", show_default=True, metavar="auto|cpu|cuda|mps")
@click.option("--amp", type=click.Choice(["bf16", "fp16"]), default=None, help="Mixed precision (CUDA only).")
@click.option("--workers", type=click.IntRange(min=0), default=2, show_default=True, help="Data-loading processes.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar; the JSONL log is still written.")
@handle_errors
def train_cmd(out, data_spec, kitti_root, kitti_raw_root, vkitti_root, data_config, config_preset, model_config,
              arch, losses, sg_loss, w_sg, w_dg, w_adv, adv_start, w_smooth, dg_sparse_weight, synthetic_ratio,
              steps, batch_size, crop, lr, lr_schedule, no_flip, augment, on_bad_file, seed, log_every, val_every,
              val_frames, ckpt_every, resume, device, amp, workers, quiet) -> None:
    """Train SG + DG (paper section 3) on KITTI depth completion and/or Virtual KITTI.

    \b
      depthmt train --data kitti,vkitti --kitti-root K --kitti-raw-root R --vkitti-root V --out runs/a
      depthmt train --out runs/a --resume auto ...            continue a run exactly
      torchrun --nproc-per-node 4 -m depthcli train ...       data-parallel (rank 0 logs and saves)
    """
    from ..data import resolve_roots
    from ..train import TrainConfig, train

    cfg = TrainConfig(
        out=str(out), data=tuple(d.strip() for d in data_spec.split(",") if d.strip()), steps=steps,
        batch_size=batch_size, crop_hw=_crop(crop), synthetic_ratio=synthetic_ratio, losses=losses, sg_loss=sg_loss,
        w_sg=w_sg, w_dg=w_dg, w_adv=w_adv, adv_start=adv_start, w_smooth=w_smooth, dg_sparse_weight=dg_sparse_weight,
        lr=lr, lr_schedule=lr_schedule, flip=not no_flip, augment=augment, on_bad_file=on_bad_file, seed=seed,
        log_every=log_every, val_every=val_every, val_frames=val_frames, ckpt_every=ckpt_every,
        workers=workers, device=device, amp=amp,
    )
    roots = resolve_roots(kitti_root, kitti_raw_root, vkitti_root, data_config)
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

    with progress:
        # skipped dataset files (--on-bad-file skip) are reported as one line each, also from loader workers
        warnings.showwarning = lambda message, *args, **kwargs: print(f"warning: {message}", file=sys.stderr)
        result = train(cfg, _model_config(config_preset, model_config, arch), roots, resume, on_event)
    if result["status"] == "interrupted":
        sys.exit(130)
