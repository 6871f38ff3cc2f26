"""``depthmt train-dg``'s options: one frozen dataclass, saved as ``scan_config.json`` in every run folder.

:class:`ScanConfig` is the single source of every default: ``depthmt train-dg`` takes its flag
defaults from it (:func:`defaults`), and ``depthmt train-dg --config FILE`` loads a JSON file of
its fields (any subset; flags given on the command line override the file). Every value is
checked for its type and range when the config is made, before any work or any file is written.
No torch here, so ``depthmt train-dg --help`` stays fast.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from ..config import DG_INPUTS
from ..errors import DataError
from ..fields import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, check_fields
from ..legacy import LegacyError, filter_scan_config
from .config import cosine_lr
from .run_config import RunConfig

SCAN_CONFIG_NAME = "scan_config.json"  #: written into the run folder
SCAN_LOSSES = ("l1+rmse", "l1")
DENSE_TARGETS = ("returns", "input")
#: the DG designs train-dg trains (the paper's sparse DG it grows into a fill DG)
TRAINED_DG_INPUTS = tuple(d for d in DG_INPUTS if d != "sparse")
#: channels of the fill choice ``--fill-choice`` adds to weights that have none (``ModelConfig.dg_choice``)
FILL_CHOICE_WIDTH = 12
#: ``--fill-choice``: train DG itself (""), or its fill choice on denser depth, on random subsets of a scan, on
#: whole scans of coarse rings or on whole scans of fine rings
FILL_CHOICES = ("", "denser", "rings", "coarse", "fine")
#: the fill choices that take a frame's whole scan (after the column brackets), its annotated depth the target
WHOLE_SCAN_CHOICES = ("coarse", "fine")
#: the share of each val folder's ground truth a fill-choice run is scored with as the input
FILL_CHOICE_VAL_SHARE = 0.25
#: allowed values of ScanConfig's numeric fields (each element of a tuple)
SCAN_RANGES = {"steps": AT_LEAST_ONE, "batch_size": AT_LEAST_ONE, "lr": POSITIVE, "crop_hw": AT_LEAST_ONE,
               "crop_band": AT_LEAST_ONE, "ring_steps": AT_LEAST_ONE, "keep_range": FRACTION, "full_rings": FRACTION,
               "val_every": AT_LEAST_ONE, "log_every": AT_LEAST_ONE, "ckpt_every": AT_LEAST_ONE,
               "dense_fraction": FRACTION, "accumulated_fraction": FRACTION, "accumulated_keep": FRACTION,
               "input_weight": NON_NEGATIVE, "annotated_target": FRACTION, "ring_keep": FRACTION}


@dataclass(frozen=True)
class ScanConfig(RunConfig):
    """Options of :func:`depthcli.train.scans.train_dg_on_scans`.

    Attributes:
        out: run folder. steps, batch_size, lr (Adam, cosine to 0), crop_hw (random crop from
        the bottom ``crop_band`` rows, where a scan has returns), seed. ring_steps: input = every
        k-th ring, k drawn from these. keep_range: then a fraction drawn from this range of the
        input points is kept (1.0 with probability ``full_rings``). val_every: steps between
        scores on ``val_dirs`` (val_selection-layout folders, e.g. realval completion sets).
        log_every / ckpt_every: steps between lines of ``log.jsonl`` / writes of ``ckpt.pt``.
        dense_fraction: share of samples whose input is SG's output on the scan's image.
        accumulated_fraction: share of the samples of frames with annotated ground truth whose
        input is ``accumulated_keep`` of it (the rest is the target). dg_input: the DG trained
        (``"fill"`` or ``"snap"``, see ``models.DG_DESIGNS``; None: the starting weights' own,
        ``"fill"`` for the paper's DG). input_weight: weight of an L1 term at the input's own
        returns (DG's answer there should be what it was given). loss: on the held-out returns,
        ``"l1"`` (their mean absolute error) or ``"l1+rmse"`` (that plus the batch's root mean
        squared error: the two figures completion is judged by; L1 alone picks one side of a
        depth edge, which the squared error punishes when it is the wrong one).
        dense_target: what DG learns on SG's dense output: ``"returns"`` (the scan's returns: DG
        corrects SG, and ``estimate`` changes) or ``"input"`` (SG's output itself: DG passes a
        dense input through, so ``estimate`` stays SG's answer whatever the scans teach DG).
        annotated_target: share of the ring / point splits of frames with annotated ground
        truth whose target is that ground truth wherever the input has no return (between the
        rings too) instead of the held-out returns alone.
        fill_choice: ``""`` (train DG), or train one of DG's learned fill choices
        (``models.FillChoice``, added with ``FILL_CHOICE_WIDTH`` channels if the starting weights
        have none) and nothing else, DG staying as it was: ``"denser"``, the choice on depth
        denser than a scan (every sample an ``accumulated_keep`` share of a frame's annotated
        depth in, the rest the target; in-loop validation then scores a seeded 25 % of each val
        folder's ground truth in, ``benchmarks/dense_input.py``'s protocol), or ``"rings"``, the
        choice on random subsets of a scan (every sample a ``ring_keep`` share of a scan's
        returns in, the held-out returns the target; no ground truth needed), or ``"coarse"``,
        the choice on whole scans of coarse rings (``fills.coarse_rings``: every sample a frame's
        whole scan in, after the column brackets, its annotated depth the target; only such scans
        are used), or ``"fine"``, the same on whole scans of fine rings (``fills.fine_rings``: a
        128-beam LiDAR's).
    """


    KIND: ClassVar[str] = "train-dg"
    out: str
    steps: int = 2000
    batch_size: int = 4
    lr: float = 1e-3
    crop_hw: tuple[int, int] = (256, 512)
    crop_band: int = 352
    ring_steps: tuple[int, ...] = (1, 2, 2, 4, 4, 8)
    keep_range: tuple[float, float] = (0.1, 1.0)
    full_rings: float = 0.4
    seed: int = 0
    val_every: int = 500
    log_every: int = 50
    ckpt_every: int = 500
    dense_fraction: float = 0.15
    accumulated_fraction: float = 0.25
    accumulated_keep: tuple[float, float] = (0.05, 0.5)
    dg_input: str | None = None
    input_weight: float = 0.2
    loss: str = "l1+rmse"
    dense_target: str = "returns"
    annotated_target: float = 0.0
    fill_choice: str = ""
    ring_keep: tuple[float, float] = (0.1, 0.7)

    def __post_init__(self) -> None:
        check_fields(self, SCAN_RANGES, DataError)  # types (JSON can hold anything) and ranges
        if not self.out:
            raise DataError("out (the run folder) must be a non-empty path; pass --out RUN_DIR")
        for name in ("keep_range", "accumulated_keep"):
            low, high = getattr(self, name)
            if not 0.0 < low <= high:
                raise DataError(f"{name} must be [low, high] with 0 < low <= high <= 1, got {list(getattr(self, name))}")
        low, high = self.ring_keep
        if not 0.0 < low <= high < 1.0:
            raise DataError(f"ring_keep must be [low, high] with 0 < low <= high < 1, got {list(self.ring_keep)}")
        for name, allowed in (("loss", SCAN_LOSSES), ("dense_target", DENSE_TARGETS), ("fill_choice", FILL_CHOICES)):
            if getattr(self, name) not in allowed:
                raise DataError(f"--{name.replace('_', '-')} must be one of {', '.join(allowed)}, "
                                f"got {getattr(self, name)!r}")
        if self.dg_input is not None and self.dg_input not in TRAINED_DG_INPUTS:
            raise DataError(f"--dg-input must be one of {', '.join(TRAINED_DG_INPUTS)}, got {self.dg_input!r}")

    def lr_at(self, step: int) -> float:
        """Learning rate of step ``step`` (0-based): cosine from ``lr`` to 0, a pure function of the step."""
        return cosine_lr(self.lr, step, self.steps)

    @classmethod
    def _upgrade(cls, data: dict[str, Any]) -> dict[str, Any]:
        """Options an older depthmt had, read through :func:`depthcli.legacy.filter_scan_config`."""
        try:
            return filter_scan_config(data)
        except LegacyError as exc:
            raise DataError(str(exc)) from None


def defaults() -> dict[str, Any]:
    """Field name -> default value (``out`` has none): what the CLI shows and starts from."""
    return ScanConfig.defaults()

