"""Model configuration: a frozen dataclass that fully describes SG, DG and the discriminators.

The same code builds a tiny network for tests, the small default and the paper-size model;
only these numbers change. Configs are saved as plain JSON dicts inside checkpoints and
manifest entries, so inference rebuilds the exact model from them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .fields import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, Range, check_fields

#: KITTI evaluation caps depth at 80 m; the networks' output range is (min_depth_m, max_depth_m]
#: (a completion of returns beyond it may reach their fill, see DenseGenerator).
DEFAULT_MAX_DEPTH_M = 80.0
DEFAULT_MIN_DEPTH_M = 1e-3
#: layer counts and widths; the other fields' ranges are checked in ``ModelConfig.__post_init__``
MODEL_RANGES = {"base_width": AT_LEAST_ONE, "max_width": AT_LEAST_ONE, "disc_width": AT_LEAST_ONE,
                "disc_layers": AT_LEAST_ONE, "dg_choice": NON_NEGATIVE,
                "dg_ring_choice": NON_NEGATIVE, "dg_coarse_choice": NON_NEGATIVE, "dg_fine_choice": NON_NEGATIVE,
                "sg_blocks": NON_NEGATIVE,
                "dg_choice_median": FRACTION, "dg_above_widen": Range(0, 8)}
#: the DG designs (``ModelConfig.dg_input``; each one's parts: ``depthcli.models.DG_DESIGNS``)
DG_INPUTS = ("sparse", "fill", "snap")
#: the architectures: SG -> DG (the paper's model) or one SG-shaped network (its SN ablation)
ARCHS = ("full", "single")


@dataclass(frozen=True)
class ModelConfig:
    """Width and depth of the sparse generator (SG), dense generator (DG) and discriminators.

    Attributes:
        base_width: channels of the first encoder layer; layer i has
            ``min(base_width * 2**i, max_width)`` channels.
        max_width: cap on the channel count of any level.
        num_levels: number of stride-2 encoder levels; the network stride is ``2**num_levels``.
        disc_width: channels of the discriminators' first layer.
        disc_layers: number of stride-2 layers in each discriminator.
        max_depth_m: upper bound of SG's output and of DG's answer, in metres, except that a
            fill / snap DG never cuts a fill of returns beyond it (a scan reaching 120 m).
        min_depth_m: lower bound of the dense outputs, in metres (outputs are > 0).
        arch: ``"full"`` (SG -> DG, the paper's model) or ``"single"`` (the paper's SN
            ablation: one SG-shaped network that regresses dense depth from RGB).
        dg_input: one of :data:`DG_INPUTS`: ``"sparse"`` (the paper's DG: one sparse-depth channel
            in, depth out), ``"fill"`` (DG sees a pyramid fill of its input, a row/column fill,
            the validity mask and the fill level, and predicts a residual on the fill; see
            ``fills.pyramid_fill``) or ``"snap"`` (as ``"fill"``, plus the row and column line
            fills of ``fills.line_channels``, and DG may take one of those fills per pixel).
            Older checkpoints' designs and removed fields are read by :mod:`depthcli.legacy`.
        rgb_contrast_std: 0, or the grey-level standard deviation (of 255) that every image is
            brought to before SG, in training and inference alike
            (:func:`depthcli.transforms.normalize_contrast`, on the whole frame before any crop).
        dg_choice: 0, or the width of DG's learned per-pixel choice among its answer and the
            classical fills on depth denser than a scan (``models.FillChoice``, trained by
            ``depthmt train-dg --fill-choice``); 0 leaves the median fill there
            (``fills.median_fill``). Estimation and scans never use it.
        dg_choice_median: the median fill's share in the answer on depth denser than a scan where
            DG has that choice: ``(1 - s) x choice + s x median fill`` (0: the choice alone). The
            choice learned from synthetic depth, and on real accumulated depth the median fill is
            the better of the two (docs/evaluation.md, "Real accumulated depth").
        dg_ring_choice: 0, or the width of a second such choice, on random subsets of a scan
            (``fills.thinned_rings``), after the row fills (``depthmt train-dg --fill-choice rings``,
            trained on held-out returns of real scans); 0 leaves the row fills' answer there.
        dg_coarse_choice: 0, or the width of a third such choice, on whole scans of a LiDAR whose
            returns lie pixels apart along its rings (``fills.coarse_rings``: a VLP-16's or VLP-32C's),
            after the column brackets (``depthmt train-dg --fill-choice coarse``, trained on such
            scans' annotated depth); 0 leaves the column brackets' answer there.
        dg_fine_choice: 0, or the width of a fourth such choice, on whole scans of a LiDAR whose rings
            lie at most a few rows apart on the road (``fills.fine_rings``: a 128-beam one's, as the
            simulated OS1-128), after the column brackets (``depthmt train-dg --fill-choice fine``);
            0 leaves the column brackets' answer there.
        dg_above_widen: above a scan's top ring, where DG has neither evidence nor training, a fill /
            snap DG's answer continues what the top row says (``fills.carry_up``): 0 repeats each
            column's top depth up to the image's top (a streak per step of the top row); ``s`` > 0
            takes the geometric mean of the top row within ``round(s x d)`` columns, ``d`` rows
            above the top (at most ``fills.ABOVE_TOP_WIDEST``): a continuation that widens and
            smooths with the height. Estimation (SG's dense answer has no top) never uses it.
        sg_blocks: residual blocks after each of SG's encoder layers at 1/16 of the input's
            resolution and coarser (``models.RefineBlock``): more layers where SG's features are
            coarse. A new block is the identity, so trained weights can be grown by them and
            fine-tuned (``depthmt train --weights W --model-config`` holding this field).
    """

    base_width: int = 16
    max_width: int = 128
    num_levels: int = 5
    disc_width: int = 32
    disc_layers: int = 4
    max_depth_m: float = DEFAULT_MAX_DEPTH_M
    min_depth_m: float = DEFAULT_MIN_DEPTH_M
    arch: str = "full"
    dg_input: str = "sparse"
    rgb_contrast_std: float = 0.0
    dg_choice: int = 0
    dg_ring_choice: int = 0
    dg_coarse_choice: int = 0
    dg_fine_choice: int = 0
    sg_blocks: int = 0
    dg_choice_median: float = 0.0
    dg_above_widen: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, MODEL_RANGES)  # a JSON file's 16.5 or "16" is refused here, not in a layer
        if self.base_width < 1 or self.max_width < self.base_width:
            raise ValueError(f"base_width={self.base_width} / max_width={self.max_width} are invalid")
        if not 1 <= self.num_levels <= 8:
            raise ValueError(f"num_levels must be in 1..8, got {self.num_levels}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError("need 0 < min_depth_m < max_depth_m")
        if self.arch not in ARCHS:
            raise ValueError(f"arch must be {' or '.join(map(repr, ARCHS))}, got {self.arch!r}")
        if not (self.rgb_contrast_std == 0 or 1 <= self.rgb_contrast_std <= 255):
            raise ValueError(f"rgb_contrast_std must be 0 (off) or in 1..255, got {self.rgb_contrast_std}")
        if self.dg_input not in DG_INPUTS:
            raise ValueError(f"dg_input must be {', '.join(map(repr, DG_INPUTS))}, got {self.dg_input!r}")

    @property
    def stride(self) -> int:
        """Input height and width are padded to a multiple of this."""
        return 2**self.num_levels

    def widths(self) -> list[int]:
        """Channel count of encoder layers 0..num_levels-1 (layer i works at 1/2**(i+1) scale)."""
        return [min(self.base_width * 2**i, self.max_width) for i in range(self.num_levels)]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        """Build from a dict, refusing unknown keys (a typo must not be silently ignored)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown model config keys: {', '.join(unknown)}")
        return cls(**data)


#: Named configurations. ``tiny`` exists for tests; ``small`` is the shipped default's size;
#: ``paper`` follows the widths of the paper's pix2pix-style generators. ``small`` has 7 levels
#: (stride 128): each SG encoder level is one 3x3 stride-2 convolution, so 5 levels see about
#: 125 pixels, too little of a 375-row frame to place the road and horizon; with 7 the receptive
#: field (~500 px) spans the frame's height, at +20 % FLOPs (the extra levels work at 1/64 and 1/128).
PRESETS: dict[str, ModelConfig] = {
    "tiny": ModelConfig(base_width=4, max_width=16, num_levels=3, disc_width=4, disc_layers=2),
    "small": ModelConfig(base_width=16, max_width=128, num_levels=7, disc_width=32, disc_layers=4),
    "paper": ModelConfig(base_width=64, max_width=512, num_levels=5, disc_width=64, disc_layers=4),
}
