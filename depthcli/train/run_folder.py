"""The run folder of ``depthmt train``: what a run writes, and reading it back to resume.

``RUN_DIR/``:

* ``train_config.json``: the :class:`~depthcli.train.config.TrainConfig` of the latest start
  (``depthmt train --config RUN_DIR/train_config.json --out NEW_DIR`` repeats the run);
* ``ckpt.pt`` (+ ``.sha256``): the latest checkpoint, the same plain dict that
  :mod:`depthcli.weights` reads for inference (``config`` + ``model``) plus the training state
  (optimisers, discriminators, step, RNG, the training config);
* ``log.jsonl``: one JSON object per logged step and per validation;
* ``final.pt`` (+ ``.sha256``): the finished weights, without training state;
* ``manifest_entry.json``: a ``{name: entry}`` object ready for ``weights_manifest.json``.

A folder holding a run is never started over by accident: without ``--resume``,
:func:`claim` refuses it unless ``--overwrite`` says so, and then the old run's files go
first (:func:`clear_run`), so no old ``final.pt`` or log lines stay beside the new run.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import IO, Any

import torch

from ..config import ModelConfig
from ..errors import DataError
from ..atomic import atomic_write
from ..weights import read_checkpoint, read_sidecar, save_checkpoint
from .config import CONFIG_NAME, TrainConfig
from .data import Splits
from .scan_config import SCAN_CONFIG_NAME

CHECKPOINT_NAME, FINAL_NAME, LOG_NAME, ENTRY_NAME = "ckpt.pt", "final.pt", "log.jsonl", "manifest_entry.json"
BEST_NAME = "best.pt"
#: what a run writes (checkpoints also have a ``.sha256`` side file); any of them marks a run folder
RUN_FILES = (FINAL_NAME, CHECKPOINT_NAME, BEST_NAME, LOG_NAME, ENTRY_NAME, CONFIG_NAME, SCAN_CONFIG_NAME)
WEIGHTS_LICENSE = "MIT (weights); the training data's own terms apply (KITTI, Virtual KITTI: CC BY-NC-SA 3.0)"


def read_resume_checkpoint(out: Path, resume: str | None) -> dict[str, Any] | None:
    """The checkpoint to continue from: ``resume`` is None, a path, or ``"auto"`` (``out/ckpt.pt`` if any).

    Raises:
        DataError: an explicit path that does not exist.
    """
    path = out / CHECKPOINT_NAME if resume == "auto" else Path(resume) if resume else None
    if path is not None and path.is_file():
        return read_checkpoint(path, read_sidecar(path))
    if path is not None and resume != "auto":
        raise DataError(f"{path}: checkpoint to resume from not found; use --resume auto to start fresh")
    return None


def check_writable(out: Path) -> None:
    """Refuse a run folder that is a file, lies under a file, or cannot be created or written.

    Raises:
        DataError: naming the path and what to do.
    """
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: exists and is not a folder; give --out a folder for the run")
    existing = next((p for p in (out, *out.parents) if p.exists()), Path("."))
    if not existing.is_dir():
        raise DataError(f"{out}: {existing} is a file, so the run folder cannot be created; choose another --out")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DataError(f"{out}: {existing} is not writable; choose another --out")


def run_files(out: Path) -> list[str]:
    """Names of :data:`RUN_FILES` present in ``out`` (an earlier run's)."""
    return [name for name in RUN_FILES if (out / name).exists()]


def claim(out: Path, resuming: bool, overwrite: bool, resume_asked: bool = False) -> None:
    """Refuse to start a fresh run in a folder holding one, unless ``overwrite``.

    ``resuming`` (a checkpoint was found for ``--resume``) continues the run and is always allowed;
    ``resume_asked`` (``--resume auto`` found none) only changes the advice.

    Raises:
        DataError: ``out`` is unusable (:func:`check_writable`), or holds a run and neither
            ``resuming`` nor ``overwrite``.
    """
    check_writable(out)
    found = run_files(out) if out.is_dir() else []
    if found and not resuming and not overwrite:
        kind = "finished" if FINAL_NAME in found else "previous"
        advice = f"it has no {CHECKPOINT_NAME} to resume from; " if resume_asked else "continue it with --resume auto, "
        raise DataError(f"{out}: holds a {kind} run ({', '.join(found)}); {advice}start it over with --overwrite, "
                        "or choose another --out")


def clear_run(out: Path) -> None:
    """Delete an earlier run's :data:`RUN_FILES` and side files from ``out`` (other files stay)."""
    for name in RUN_FILES:
        for path in (out / name, out / f"{name}.sha256"):
            path.unlink(missing_ok=True)


def start(out: Path, cfg, fresh: bool, name: str = CONFIG_NAME) -> None:
    """Create the run folder, delete an earlier run's files when ``fresh`` (see :func:`claim`), write the config."""
    out.mkdir(parents=True, exist_ok=True)
    if fresh:
        clear_run(out)
    write_config(out, cfg, name)


def write_config(out: Path, cfg: TrainConfig, name: str = CONFIG_NAME) -> Path:
    """Write ``cfg`` as ``name`` (``train_config.json``; train-dg's ``scan_config.json``), replacing the previous start's."""
    path = out / name
    atomic_write(path, cfg.to_json().encode("utf-8"), overwrite=True)
    return path


class Log:
    """``log.jsonl``, one JSON object a line, flushed at once; ``enabled=False`` (ranks > 0) writes nothing.

    On resume the records of steps after ``start_step`` are dropped first: a run killed after
    its last checkpoint logged steps that will now be redone.
    """

    def __init__(self, out: Path, start_step: int, enabled: bool = True):
        self.file: IO[str] | None = None
        if not enabled:
            return
        path = out / LOG_NAME
        if start_step > 0 and path.is_file():
            kept = [line for line in path.read_text(encoding="utf-8").splitlines()
                    if line.strip() and json.loads(line).get("step", 0) <= start_step]
            path.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
        self.file = open(path, "a", encoding="utf-8")

    def __call__(self, record: dict) -> None:
        if self.file is not None:
            self.file.write(json.dumps(record) + "\n")
            self.file.flush()

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


def rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, torch.Tensor], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def save(path: Path, step: int, cfg: TrainConfig, model_config: ModelConfig, splits: Splits, state,
         device: torch.device, training_state: bool = True) -> str:
    """Write a checkpoint of ``state`` (a :class:`~depthcli.train.loop.TrainState`) at ``step``.

    Returns:
        The file's SHA-256 (also written to its ``.sha256`` side file).
    """
    meta = {"train_config": cfg.to_dict(), "data": data_description(splits), "step": step}
    extra = {}
    if training_state:
        extra = {"optimizers": {"g": state.opt_g.state_dict(), "d": state.opt_d.state_dict()},
                 "discriminators": state.discriminators.state_dict(), "rng": rng_state(device),
                 "train_config": cfg.to_dict()}
    return save_checkpoint(path, model_config, state.model.state_dict(), step=step, meta=meta, **extra)


def write_final(out: Path, step: int, cfg: TrainConfig, model_config: ModelConfig, splits: Splits, state,
                device: torch.device, val: dict[str, dict[str, float]]) -> Path:
    """Write ``final.pt`` (weights only) and ``manifest_entry.json``; returns the ``final.pt`` path."""
    final = out / FINAL_NAME
    sha256 = save(final, step, cfg, model_config, splits, state, device, training_state=False)
    entry = manifest_entry(out.name, final, sha256, model_config, splits, val, cfg)
    (out / ENTRY_NAME).write_text(json.dumps(entry, indent=2) + "\n", encoding="utf-8")
    return final


def data_description(splits: Splits) -> str:
    """e.g. ``kitti train (/data/kitti): 85898 frames; vkitti 2 (/data/vkitti): 21260 frames``."""
    return "; ".join(report.summary() for report in splits.reports)


def _transfer_description(cfg: TrainConfig | None) -> str:
    """What besides the data shaped the weights: starting weights, a frozen DG, style photos."""
    if cfg is None:
        return ""
    parts = [f"started from {cfg.weights}"] if cfg.weights else []
    if cfg.freeze == "dg":
        parts.append("DG frozen")
    if cfg.style_photos and (cfg.style_prob or cfg.detail_prob):
        parts.append(f"Fourier style transfer (p={cfg.style_prob}) and photo detail (p={cfg.detail_prob}) from the "
                     f"unlabelled photos in {cfg.style_photos}")
    return "; " + "; ".join(parts) if parts else ""


def manifest_entry(name: str, final: Path, sha256: str, model_config: ModelConfig, splits: Splits,
                   val: dict[str, dict[str, float]], cfg: TrainConfig | None = None) -> dict[str, dict]:
    """A ``{name: entry}`` object ready to paste into ``weights_manifest.json``'s ``weights``.

    ``file`` is a content-addressed name: copy ``final.pt`` to ``$DEPTHMT_HOME/<file>``.
    """
    metrics = {domain: {k: (None if isinstance(v, float) and math.isnan(v) else round(v, 6)) for k, v in m.items()}
               for domain, m in val.items()}
    return {
        name: {
            "file": f"depthmt-{name}-{sha256[:8]}.pt",
            "sha256": sha256,
            "size": final.stat().st_size,
            "urls": [],
            "config": model_config.to_dict(),
            "trained_on": data_description(splits) + _transfer_description(cfg),
            "metrics": {"validation": metrics},
            "license": WEIGHTS_LICENSE,
            "description": f"depthmt train run '{name}'; copy {final} to $DEPTHMT_HOME under 'file'",
        }
    }
