"""Training options: one frozen dataclass, saved as ``train_config.json`` in every run folder.

:class:`TrainConfig` is the single source of every default: ``depthmt train`` takes its flag
defaults from it, and ``depthmt train --config FILE`` loads a JSON file of its fields (any
subset; flags given on the command line override the file).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from ..errors import DataError
from .run_config import RunConfig
from ..fields import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, Range, check_fields

LOSS_SETS = ("l1", "l1+adv", "all")
SG_LOSSES = ("returns", "all")
DEPTH_LOSSES = ("l1", "log")
LR_SCHEDULES = ("constant", "cosine")
DATA_CHOICES = ("kitti", "vkitti")
AMP_CHOICES = ("bf16", "fp16")
ON_BAD_FILE = ("stop", "skip")
FREEZE_CHOICES = ("none", "dg")
#: checkpoint selection by real-frame validation: name -> (metric of the ``real`` domain, higher is better)
SELECT_BY = {"real_abs_rel": ("estimate_abs_rel", False), "real_delta1": ("estimate_delta1", True)}
CONFIG_NAME = "train_config.json"  #: written into the run folder
ADAM_BETA = Range(0, 0.999999)  #: Adam refuses a beta of 1
#: allowed values of the numeric fields (each element of crop_hw), checked with the types on every read
RANGES = {
    "steps": AT_LEAST_ONE, "batch_size": AT_LEAST_ONE, "crop_hw": AT_LEAST_ONE, "synthetic_ratio": FRACTION,
    "w_sg": NON_NEGATIVE, "w_dg": NON_NEGATIVE, "w_adv": NON_NEGATIVE, "w_smooth": NON_NEGATIVE,
    "dg_sparse_weight": NON_NEGATIVE, "lr": POSITIVE, "beta1": ADAM_BETA,
    "beta2": ADAM_BETA, "log_every": AT_LEAST_ONE, "val_every": AT_LEAST_ONE, "val_frames": NON_NEGATIVE,
    "ckpt_every": AT_LEAST_ONE, "workers": NON_NEGATIVE, "style_prob": FRACTION, "detail_prob": FRACTION,
    "refine_lr_scale": POSITIVE,
}


def cosine_lr(lr: float, step: int, steps: int) -> float:
    """Cosine decay from ``lr`` at step 0 towards 0 at ``steps`` (0-based ``step``)."""
    return lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))


@dataclass(frozen=True)
class TrainConfig(RunConfig):
    """Everything about a run except the model's shape (:class:`ModelConfig`) and the data roots.

    Loss weights are the paper's (150, 100, 10, 1). ``sg_loss`` says where eq. 1 compares SG's
    output with ``y_s``: ``"returns"`` (default) only at pixels where the scan has a return,
    ``"all"`` at every pixel, as eq. 1 is printed. With random real scan masks the target is 0 at
    ~95 % of pixels, so under ``"all"`` the per-pixel L1 optimum is 0 and SG collapses to ~0
    output, leaving DG nothing to estimate from. ``depth_loss`` ``"l1"`` (the paper) compares
    depths in metres / ``max_depth_m``; ``"log"`` compares their logarithms (a relative error, as
    Abs Rel counts it; :func:`depthcli.train.losses.log_l1_masked`) in the SG, DG and
    ``dg_sparse_weight`` terms. ``dg_sparse_weight`` > 0 (default 100) adds an
    L1 term ``|DG(y_s) - y_d|`` (masked), training DG on the LiDAR-like input it gets in
    ``depthmt complete``; 0 keeps the paper's recipe (DG trained only through SG's output).

    Other fields: ``data`` training domains; ``crop_hw`` random crop (pixels); ``synthetic_ratio``
    probability that a sample is drawn from Virtual KITTI; ``adv_start`` first step with the
    discriminators; ``beta1, beta2`` Adam's; ``flip`` random horizontal flips; ``augment`` camera
    and LiDAR augmentation (:mod:`depthcli.augment`); ``on_bad_file`` ``stop`` or ``skip`` an
    unreadable dataset file; ``*_every`` in steps; ``val_frames`` per domain; ``workers``
    data-loading processes; ``amp`` ``bf16`` / ``fp16`` (CUDA) or None.

    Fine-tuning and transfer: ``weights`` starts the model from trained weights (a manifest name
    or a checkpoint path, sha256-verified; its model config wins over the preset); ``freeze``
    ``"dg"`` keeps DG fixed (parameters and BatchNorm statistics), so only SG learns and
    ``depthmt complete`` stays exactly as it was; ``style_photos`` a folder of real photographs
    whose low-frequency Fourier amplitude replaces the training image's with probability
    ``style_prob`` (:func:`depthcli.augment.real_style`), and their fine detail is laid over it
    with probability ``detail_prob`` (:func:`depthcli.augment.photo_detail`). ``level_vkitti_cameras``
    scales each Virtual KITTI frame's depths to KITTI's 1.65 m camera height, its own fitted to its
    road (:func:`depthcli.data.level_camera`), for cameras mounted at other heights.
    ``refine_lr_scale``: SG's residual refinement blocks (``ModelConfig.sg_blocks``) learn at this
    multiple of ``lr``: blocks just added to trained weights start as the identity and have far to go.
    ``real_scale_invariant`` scores each real (non-synthetic) sample's outputs after scaling them
    by their median ratio to its targets (:func:`depthcli.train.losses.scale_aligned`): real frames
    then teach shapes, synthetic ones metric scale.
    """

    out: str

    KIND: ClassVar[str] = "training"
    data: tuple[str, ...] = DATA_CHOICES
    steps: int = 10000
    batch_size: int = 4
    crop_hw: tuple[int, int] = (256, 512)
    synthetic_ratio: float = 0.5
    losses: str = "all"
    sg_loss: str = "returns"
    depth_loss: str = "l1"
    w_sg: float = 150.0
    w_dg: float = 100.0
    w_adv: float = 10.0
    w_smooth: float = 1.0
    adv_start: int = 0
    dg_sparse_weight: float = 100.0
    lr: float = 1e-4
    lr_schedule: str = "constant"
    beta1: float = 0.5
    beta2: float = 0.999
    flip: bool = True
    augment: bool = False
    on_bad_file: str = "stop"
    seed: int = 0
    log_every: int = 10
    val_every: int = 500
    val_frames: int = 20
    ckpt_every: int = 500
    workers: int = 2
    device: str = "auto"
    amp: str | None = None
    real_val: str | None = None
    real_val_root: str | None = None
    select_by: str | None = None
    weights: str | None = None
    freeze: str = "none"
    style_photos: str | None = None
    style_prob: float = 0.5
    detail_prob: float = 0.0
    level_vkitti_cameras: bool = False
    real_scale_invariant: bool = False
    refine_lr_scale: float = 1.0

    #: the fields ``depthmt train`` has no flag for (set in the ``--config`` file): messages name
    #: them as the field, the others as the flag (tests/test_train_config.py keeps it in step)
    CONFIG_ONLY: ClassVar[frozenset[str]] = frozenset({
        "beta1", "beta2", "ckpt_every", "depth_loss", "detail_prob", "dg_sparse_weight", "flip",
        "level_vkitti_cameras", "log_every", "on_bad_file", "real_scale_invariant", "real_val_root", "refine_lr_scale",
        "sg_loss", "style_prob", "synthetic_ratio", "val_every", "val_frames", "w_dg", "w_sg", "w_smooth"})

    def __post_init__(self) -> None:
        check_fields(self, RANGES, DataError)  # types and ranges first: "steps": "two" or "flip": "no" end here
        choices = (("losses", LOSS_SETS), ("sg_loss", SG_LOSSES), ("depth_loss", DEPTH_LOSSES),
                   ("lr_schedule", LR_SCHEDULES), ("on_bad_file", ON_BAD_FILE), ("freeze", FREEZE_CHOICES))
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                option = name if name in self.CONFIG_ONLY else f"--{name.replace('_', '-')}"
                raise DataError(f"{option} must be one of {', '.join(allowed)}, got '{getattr(self, name)}'")
        if not self.data or any(d not in DATA_CHOICES for d in self.data):
            raise DataError(f"--data must be kitti, vkitti or kitti,vkitti, got '{','.join(self.data)}'")
        if self.depth_loss == "log" and self.sg_loss == "all":
            raise DataError('depth_loss "log" needs sg_loss "returns": under "all" most SG targets are 0, '
                            'which has no logarithm')
        if self.amp not in (None, *AMP_CHOICES):
            raise DataError(f"--amp must be bf16 or fp16, got '{self.amp}'")
        if self.adv_start < 0:
            raise DataError(f"--adv-start must be >= 0, got {self.adv_start}")
        if self.steps < 1 or self.batch_size < 1:
            raise DataError("--steps and --batch-size must be >= 1")
        if self.select_by not in (None, *SELECT_BY):
            raise DataError(f"--select-by must be one of {', '.join(SELECT_BY)}, got '{self.select_by}'")
        if self.select_by is not None and self.real_val is None:
            raise DataError("--select-by needs --real-val LIST (the frames it selects by)")
        for name in ("style_prob", "detail_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise DataError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if len(self.crop_hw) != 2:
            raise DataError(f"crop_hw must be [height, width], got {list(self.crop_hw)}")

    @property
    def use_adv(self) -> bool:
        return self.losses in ("l1+adv", "all") and self.w_adv > 0

    @property
    def use_smooth(self) -> bool:
        return self.losses == "all" and self.w_smooth > 0

    def adv_at(self, step: int) -> bool:
        """Whether step ``step`` (0-based) trains the discriminators and has the adversarial term."""
        return self.use_adv and step >= self.adv_start

    def lr_at(self, step: int) -> float:
        """Learning rate of step ``step`` (0-based): constant (paper) or cosine from ``lr`` to 0.

        A pure function of the step, so a resumed run follows the same schedule exactly.
        """
        if self.lr_schedule == "cosine":
            return cosine_lr(self.lr, step, self.steps)
        return self.lr


def defaults() -> dict[str, Any]:
    """Field name -> default value (``out`` has none): what the CLI shows and starts from."""
    return TrainConfig.defaults()
