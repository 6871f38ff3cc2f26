"""The networks, as pure ``nn.Module``s: no file access, no device choice, no inference mode.

Names follow the paper (Atapour-Abarghouei & Breckon, 3DV 2019, section 3):

* **SG**, the *sparse generator*: RGB image -> sparse depth ``y_s`` (pixels a LiDAR would not
  measure are pushed towards 0). Encoder/decoder; every layer is conv + BatchNorm +
  LeakyReLU(0.2); a skip connection joins every pair of corresponding encoder/decoder layers.
* **DG**, the *dense generator*: sparse depth -> dense depth ``y_d``. Same shape as SG, but each
  encoder layer is a residual block. Its only input is depth (0 = no measurement), so it
  completes LiDAR scans on its own, with no RGB. DG is one trunk (the U-Net) between an input
  encoder and a head, the pair picked by ``ModelConfig.dg_input`` from :data:`DG_DESIGNS`:
  ``"sparse"`` (the paper's DG: the sparse channel in, a bounded depth out), ``"fill"``
  (:func:`~depthcli.fills.pyramid_fill` and a row/column fill in, a residual on the pyramid
  fill out, which makes DG indifferent to the input's density) and ``"snap"`` (``"fill"``'s
  inputs plus the line fills of :func:`~depthcli.fills.line_channels`; a second head may take
  one of those line fills as it is).
* **D_S / D_R**, conditional DCGAN-style discriminators that see (RGB, depth) pairs; used only
  by training.

Tensors: RGB is ``B x 3 x H x W`` float in [0, 1]; depth is ``B x 1 x H x W`` metres. H and W
must be multiples of ``config.stride`` (the inference wrapper pads and crops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from .config import ModelConfig
from .fills import (CHOICE_CANDIDATES, CHOICE_FEATURES, LineNeighbours, carry_up, chosen_fill, line_channels,
                    line_neighbours, pyramid_fill, rowcol_fill)
from .layers import Parts, layout_of, split_conv, stack_channels

LEAKY_SLOPE = 0.2
#: initial output of SG and DG as a fraction of max_depth_m (15 m for 80 m, near the median scan return); see DepthHead
INIT_DEPTH_FRACTION = 0.1875
#: a fill-input DG sees [pyramid fill, row/column fill, validity mask, fill level]
FILL_INPUT_CHANNELS = 4
#: a snap DG sees those and, per axis, the linear and nearer-return fill and the span (:func:`line_channels`)
SNAP_INPUT_CHANNELS = FILL_INPUT_CHANNELS + 6
#: the line fills a snap DG may take (row, row nearest, column, column nearest)
LINE_FILLS = 4
#: their initial logit against the residual answer's 0: a new snap DG answers ~99 % fill + residual
SNAP_INIT_LOGIT = -6.0
#: the snap logits are ``conv * SNAP_LOGIT_SCALE``, so that they move as fast as the residual does
SNAP_LOGIT_SCALE = 10.0
#: a fill-input DG's residual is ``conv * max_depth_m * RESIDUAL_SCALE`` (a unit conv output = 8 m at 80 m)
RESIDUAL_SCALE = 0.1
#: SG's :class:`RefineBlock` blocks (``ModelConfig.sg_blocks``) follow encoder layers 3 on (1/16 and coarser)
REFINE_FROM_LEVEL = 3
#: a column without a return of its own takes its top from the returns this many columns aside (fills.scan_top)
SCAN_TOP_COLUMNS = 16


class ConvBNAct(nn.Sequential):
    """3x3 (or k x k) convolution + BatchNorm + LeakyReLU(0.2); the input may be split (:data:`Parts`)."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1, kernel: int = 3, act: bool = True):
        super().__init__(
            nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2, bias=False),
            nn.BatchNorm2d(out_ch),
            nn.LeakyReLU(LEAKY_SLOPE, inplace=True) if act else nn.Identity(),
        )

    def forward(self, x: Parts) -> torch.Tensor:
        if isinstance(x, torch.Tensor):
            return super().forward(x)
        conv = self[0]
        return self[2](self[1](split_conv(x, conv.weight, conv.bias, conv.stride, conv.padding)))


class ResidualBlock(nn.Module):
    """Two conv + BatchNorm layers with an identity (or 1x1 projection) shortcut."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(
            ConvBNAct(in_ch, out_ch, stride=stride),
            ConvBNAct(out_ch, out_ch, act=False),
        )
        self.shortcut = (
            nn.Identity() if stride == 1 and in_ch == out_ch else ConvBNAct(in_ch, out_ch, stride, kernel=1, act=False)
        )
        self.act = nn.LeakyReLU(LEAKY_SLOPE, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.body(x) + self.shortcut(x))


class RefineBlock(nn.Module):
    """``x + BN(conv(LeakyReLU(BN(conv(x)))))`` at one width: a residual block with no activation after
    the sum, whose last BatchNorm scale starts at 0, so that a new block is the identity and a trained
    SG grown by :attr:`ModelConfig.sg_blocks` answers exactly as before (Goyal et al. 2017's zero-gamma
    initialisation)."""

    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(ConvBNAct(channels, channels), ConvBNAct(channels, channels, act=False))
        nn.init.zeros_(self.body[1][1].weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class DepthHead(nn.Module):
    """Last layer: features -> one depth channel bounded in (min_depth_m, max_depth_m).

    The bias starts at ``init_depth_m`` (instead of the sigmoid's midpoint, 40 m for an 80 m
    range), so that a new network begins near typical depths: with Adam each parameter moves
    about ``lr`` per step, and walking a bias from the midpoint costs thousands of steps.
    """

    def __init__(self, in_ch: int, min_depth_m: float, max_depth_m: float, init_depth_m: float):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, 1, 3, padding=1)
        self.min_depth_m = min_depth_m
        self.max_depth_m = max_depth_m
        unit = (init_depth_m - min_depth_m) / (max_depth_m - min_depth_m)
        nn.init.constant_(self.conv.bias, math.log(unit / (1.0 - unit)))

    def forward(self, x: Parts) -> torch.Tensor:
        """``B x in_ch x H x W`` features (or their blocks, :data:`Parts`) -> ``B x 1 x H x W`` fp32 metres."""
        unit = torch.sigmoid(split_conv(x, self.conv.weight, self.conv.bias, 1, 1).float())
        return self.min_depth_m + (self.max_depth_m - self.min_depth_m) * unit


class Trunk(nn.Module):
    """Encoder/decoder with a skip connection between every pair of corresponding layers.

    Encoder layer i works at 1/2**(i+1) of the input resolution (each one halves it, as in
    pix2pix). The decoder upsamples bilinearly (no checkerboard artefacts), concatenates the
    encoder features of the same resolution and fuses them with conv + BatchNorm +
    LeakyReLU. The head's input (:meth:`features`) is the upsampled full-resolution features
    and the network input itself, so fine input detail (e.g. individual LiDAR returns) reaches
    the output.

    Args:
        in_ch: input channels.
        residual: encoder layers are residual blocks (DG) instead of single conv layers (SG).
        refine: :class:`RefineBlock` blocks after each encoder layer from level :data:`REFINE_FROM_LEVEL` on.
    """

    def __init__(self, in_ch: int, config: ModelConfig, residual: bool, refine: int = 0):
        super().__init__()
        widths = config.widths()
        block = ResidualBlock if residual else ConvBNAct
        ins = [in_ch] + widths[:-1]
        self.down = nn.ModuleList(block(ins[i], widths[i], stride=2) for i in range(config.num_levels))
        #: per encoder layer, the blocks after it (an empty Sequential passes its input on; no tensors)
        self.refine = nn.ModuleList(
            nn.Sequential(*(RefineBlock(widths[i]) for _ in range(refine if i >= REFINE_FROM_LEVEL else 0)))
            for i in range(config.num_levels)
        )
        self.up = nn.ModuleList(
            ConvBNAct(widths[i + 1] + widths[i], widths[i]) for i in reversed(range(config.num_levels - 1))
        )
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        #: channels of :meth:`features`
        self.feature_channels = widths[0] + in_ch

    def feature_parts(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``B x in_ch x H x W`` -> :meth:`features` as its two blocks, ``(decoder features, x)``.

        The decoder layers and the heads take their inputs as blocks (:func:`split_conv`), so
        no skip connection is ever concatenated.
        """
        skips = []
        y = x
        for layer, refine in zip(self.down, self.refine):
            y = refine(layer(y))
            skips.append(y)
        y = skips.pop()
        for layer in self.up:
            y = layer((self.upsample(y), skips.pop()))
        return self.upsample(y), x

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """``B x in_ch x H x W`` -> ``B x feature_channels x H x W``: decoder features, then ``x``."""
        return torch.cat(self.feature_parts(x), dim=1)


class SparseGenerator(Trunk):
    """SG: ``B x 3 x H x W`` RGB in [0, 1] -> ``B x 1 x H x W`` depth in metres, DG's input.

    Trained against the sparse target ``y_s`` (paper eq. 1); with ``sg_loss`` ``returns`` (the
    default) only where the scan has returns, so it answers a depth at every pixel.
    """

    def __init__(self, config: ModelConfig):
        super().__init__(3, config, residual=False, refine=config.sg_blocks)
        self.head = DepthHead(self.feature_channels, config.min_depth_m, config.max_depth_m,
                              INIT_DEPTH_FRACTION * config.max_depth_m)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.head(self.feature_parts(rgb * 2.0 - 1.0))


class Encoded(NamedTuple):
    """What a DG input encoder gives the trunk and the head.

    ``x``: ``B x C x H x W`` the trunk's input, in the DG's dtype; ``sparse``: ``B x 1 x H x W``
    the DG's input (metres, 0 = none); ``fill``: ``B x 1 x H x W`` fp32 metres, the pyramid fill
    (None for the ``"sparse"`` design); ``lines``: ``B x 4 x H x W`` fp32 metres, the line fills
    a snap head may take (None for the other designs); ``dense``: the input has a depth at every
    pixel (SG's answer), so nothing lies above a scan's top for :func:`bounded` to carry up.
    """

    x: torch.Tensor
    sparse: torch.Tensor
    fill: torch.Tensor | None
    lines: torch.Tensor | None
    dense: bool = False


class SparseInput(nn.Module):
    """The paper's DG input: the sparse channel as it is, divided by ``max_depth_m``."""

    channels = 1

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.max_depth_m = config.max_depth_m

    def forward(self, sparse: torch.Tensor, memory_format: torch.memory_format = torch.contiguous_format) -> Encoded:
        return Encoded(sparse / self.max_depth_m, sparse, None, None)

    def dense(self, depth: torch.Tensor, memory_format: torch.memory_format = torch.contiguous_format) -> Encoded:
        """:meth:`forward` of a depth at every pixel (the same encoding)."""
        return self(depth, memory_format)._replace(dense=True)


class FillInput(nn.Module):
    """``[pyramid fill, row/column fill, validity mask, fill level]``, the depths over ``max_depth_m``.

    The row/column fill (:func:`rowcol_fill`, pixels it does not reach taking the pyramid fill)
    is the strongest classical completion where scan lines are dense along the row; the network
    learns where to trust which.
    """

    channels = FILL_INPUT_CHANNELS

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.max_depth_m = config.max_depth_m
        self.levels = config.num_levels

    def _inputs(self, sparse: torch.Tensor, rows: LineNeighbours | None = None) -> tuple[list[torch.Tensor], torch.Tensor]:
        """``(the four trunk input maps, each B x 1 x H x W fp32, pyramid fill B x 1 x H x W fp32 metres)``.

        ``rows``: :func:`line_neighbours` of ``sparse`` along the rows, if the caller has it.
        """
        fill, level = pyramid_fill(sparse, self.levels)
        lines = rowcol_fill(sparse, rows)
        lines = torch.where(lines > 0, lines, fill)
        return [fill / self.max_depth_m, lines / self.max_depth_m, (sparse > 0).float(), level], fill

    def forward(self, sparse: torch.Tensor, memory_format: torch.memory_format = torch.contiguous_format) -> Encoded:
        maps, fill = self._inputs(sparse.float())
        return Encoded(stack_channels(maps, memory_format).to(sparse.dtype), sparse, fill, None)

    def _dense_inputs(self, depth32: torch.Tensor) -> list[torch.Tensor]:
        """:meth:`_inputs`' maps where every pixel is a measurement: each fill is the depth itself
        (a measured pixel keeps its value in both), the mask 1, the level 0."""
        scaled = depth32 / self.max_depth_m
        return [scaled, scaled, torch.ones_like(depth32), torch.zeros_like(depth32)]

    def dense(self, depth: torch.Tensor, memory_format: torch.memory_format = torch.contiguous_format) -> Encoded:
        """:meth:`forward` of a depth at every pixel (SG's answer), bit for bit, without the fills."""
        depth32 = depth.float()
        x = stack_channels(self._dense_inputs(depth32), memory_format)
        return Encoded(x.to(depth.dtype), depth, depth32, None, True)


class SnapInput(FillInput):
    """:class:`FillInput`'s channels and six more from :func:`line_channels`.

    Along the row and along the column: the linear and the nearer-return fill, and how far apart
    the two returns are. The four line fills also go to the head (``Encoded.lines``).
    """

    channels = SNAP_INPUT_CHANNELS

    def forward(self, sparse: torch.Tensor, memory_format: torch.memory_format = torch.contiguous_format) -> Encoded:
        sparse32 = sparse.float()
        rows = line_neighbours(sparse32, -1)  # shared by the row/column fill and the row's line channels
        maps, fill = self._inputs(sparse32, rows)
        depths, spans = line_channels(sparse32, fill, rows)
        x = stack_channels(maps + [depths / self.max_depth_m, spans], memory_format)
        return Encoded(x.to(sparse.dtype), sparse, fill, depths)

    def dense(self, depth: torch.Tensor, memory_format: torch.memory_format = torch.contiguous_format) -> Encoded:
        """:meth:`forward` of a depth at every pixel (SG's answer), bit for bit, without the fills:
        every line fill is the depth itself, every span 0."""
        depth32 = depth.float()
        maps = self._dense_inputs(depth32)
        lines = [maps[0]] * LINE_FILLS + [maps[3]] * 2
        x = stack_channels(maps + lines, memory_format)
        return Encoded(x.to(depth.dtype), depth, depth32, depth32.expand(-1, LINE_FILLS, -1, -1), True)


class SparseHead(DepthHead):
    """The paper's DG head: :class:`DepthHead` on the trunk's features."""

    def __init__(self, in_ch: int, config: ModelConfig):
        super().__init__(in_ch, config.min_depth_m, config.max_depth_m, INIT_DEPTH_FRACTION * config.max_depth_m)

    def forward(self, features: Parts, encoded: Encoded) -> torch.Tensor:  # type: ignore[override]
        return super().forward(features)


class ResidualHead(nn.Module):
    """The pyramid fill plus a learned residual, bounded (:func:`bounded`).

    The residual's convolution starts at zero, so a new DG answers the pyramid fill.
    """

    def __init__(self, in_ch: int, config: ModelConfig):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, 1, 3, padding=1)
        nn.init.zeros_(self.conv.weight)
        nn.init.zeros_(self.conv.bias)
        self.min_depth_m, self.max_depth_m = config.min_depth_m, config.max_depth_m
        self.above_widen = config.dg_above_widen

    def residual(self, features: Parts) -> torch.Tensor:
        """The correction of the pyramid fill, ``B x 1 x H x W`` fp32 metres."""
        return self.scaled(split_conv(features, self.conv.weight, self.conv.bias, 1, 1))

    def scaled(self, conv_out: torch.Tensor) -> torch.Tensor:
        """The residual conv's output -> metres."""
        return conv_out.float() * self.max_depth_m * RESIDUAL_SCALE

    def forward(self, features: Parts, encoded: Encoded) -> torch.Tensor:
        return bounded(encoded.fill + self.residual(features), encoded, self.min_depth_m, self.max_depth_m,
                       self.above_widen)


class SnapHead(ResidualHead):
    """The residual answer, or one of the four line fills as it is, by a per-pixel softmax.

    DG can so take a fill between two returns of one laser ring as it is, where it is nearly
    exact. The snap logits start at ``SNAP_INIT_LOGIT`` against the residual answer's 0 (weight
    ~0.25 % each).
    """

    def __init__(self, in_ch: int, config: ModelConfig):
        super().__init__(in_ch, config)
        self.snap = nn.Conv2d(in_ch, LINE_FILLS, 3, padding=1)
        nn.init.zeros_(self.snap.weight)
        nn.init.constant_(self.snap.bias, SNAP_INIT_LOGIT / SNAP_LOGIT_SCALE)

    def forward(self, features: Parts, encoded: Encoded) -> torch.Tensor:
        # the residual and the snap logits in one pass over the features
        weight = torch.cat([self.conv.weight, self.snap.weight])
        both = split_conv(features, weight, torch.cat([self.conv.bias, self.snap.bias]), 1, 1).float()
        logits = both[:, 1:] * SNAP_LOGIT_SCALE
        logits = torch.cat([torch.zeros_like(logits[:, :1]), logits], dim=1)
        candidates = torch.cat([encoded.fill + self.scaled(both[:, :1]), encoded.lines], dim=1)
        blend = (torch.softmax(logits, dim=1) * candidates).sum(dim=1, keepdim=True)
        return bounded(blend, encoded, self.min_depth_m, self.max_depth_m, self.above_widen)


def bounded(depth: torch.Tensor, encoded: Encoded, min_depth_m: float, max_depth_m: float,
            above_widen: float = 0.0) -> torch.Tensor:
    """``depth`` clamped to ``[min_depth_m, max(max_depth_m, fill)]``, and carried upwards above the scan.

    A completion of a scan with returns past 80 m (the HDL-64E reaches ~120 m) may answer
    up to the pyramid fill of those returns; everywhere else the bound is max_depth_m.
    Above the scan's top ring (:func:`~depthcli.fills.scan_top`) DG has neither evidence
    nor training: each column there continues DG's answer at its top row (IP-Basic's upward
    extension, :func:`~depthcli.fills.carry_up`; ``above_widen``, ``ModelConfig.dg_above_widen``,
    widens it into a smooth continuation), and takes the pyramid fill where no return lies
    within reach.
    """
    fill = encoded.fill
    limited = torch.minimum(depth.clamp(min=min_depth_m), fill.clamp(min=max_depth_m))
    if encoded.dense:  # every column's top is row 0: nothing to carry up
        return limited
    return carry_up(limited, encoded.sparse, fill.clamp(min=min_depth_m), SCAN_TOP_COLUMNS, above_widen)


@dataclass(frozen=True)
class DGDesign:
    """One DG design: the input encoder (no parameters) and the head on the trunk's features."""

    encoder: type[nn.Module]
    head: type[nn.Module]


#: ``ModelConfig.dg_input`` -> its DG design (the names: :data:`depthcli.config.DG_INPUTS`)
DG_DESIGNS: dict[str, DGDesign] = {
    "sparse": DGDesign(SparseInput, SparseHead),
    "fill": DGDesign(FillInput, ResidualHead),
    "snap": DGDesign(SnapInput, SnapHead),
}


class FillChoice(nn.Module):
    """DG's learned per-pixel choice on depth denser than a scan: ``(sparse, dense) -> dense``.

    Three small convolutions (a 3 x 3, a dilated 3 x 3, a 1 x 1: a 9 x 9 view of the returns)
    read :func:`~depthcli.fills.choice_inputs`' features and answer a softmax weight per
    candidate (DG's answer, the line blend, the nearest return, the four line fills); the
    output is their weighted sum, the measured returns keep ``dense``'s value
    (:func:`~depthcli.fills.chosen_fill`). The last layer starts at zero (equal weights). Runs
    in fp32 whatever the rest of the model's precision: its inputs are the fills' fp32 maps.
    ``classical_fills`` takes its :meth:`weight_list` in place of the median fill.
    """

    def __init__(self, width: int):
        super().__init__()
        self.features = nn.Conv2d(CHOICE_FEATURES, width, 3, padding=1)
        self.context = nn.Conv2d(width, width, 3, padding=2, dilation=2)
        self.weights = nn.Conv2d(width, CHOICE_CANDIDATES, 1)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def weight_list(self) -> list[torch.Tensor]:
        """Its six tensors in fp32, as :func:`~depthcli.fills.chosen_fill` takes them."""
        first, second, last = self.features.bias, self.context.bias, self.weights.bias
        assert first is not None and second is not None and last is not None  # (TorchScript: Optional refined)
        return [self.features.weight.float(), first.float(), self.context.weight.float(), second.float(),
                self.weights.weight.float(), last.float()]

    def forward(self, sparse: torch.Tensor, dense: torch.Tensor) -> torch.Tensor:
        return chosen_fill(sparse.float(), dense.float(), self.weight_list())


class DenseGenerator(Trunk):
    """DG: ``B x 1 x H x W`` sparse depth in metres (0 = none) -> dense depth in metres.

    One trunk (residual encoder blocks) between an input encoder and a head, both taken from
    :data:`DG_DESIGNS` by ``config.dg_input``:

    * ``"sparse"``: the paper's DG, the sparse channel in, a bounded depth out.
    * ``"fill"``: :class:`FillInput` in; out the pyramid fill plus a learned residual (zero at
      initialisation, so a new DG already answers the pyramid fill), bounded by :func:`bounded`.
    * ``"snap"``: :class:`SnapInput` in; :class:`SnapHead` answers per pixel a softmax weight for
      the residual answer and for each of the four line fills. A fill DG grows into a snap DG
      that answers about the same (:func:`depthcli.legacy.convert_dg`).
    """

    def __init__(self, config: ModelConfig):
        design = DG_DESIGNS[config.dg_input]
        super().__init__(design.encoder.channels, config, residual=True)
        self.dg_input = config.dg_input
        self.encoder = design.encoder(config)
        self.head = design.head(self.feature_channels, config)
        #: the learned fill choice on depth denser than a scan (``config.dg_choice``), or None
        self.choice = FillChoice(config.dg_choice) if config.dg_choice else None
        #: the same on random subsets of a scan (``config.dg_ring_choice``), or None
        self.ring_choice = FillChoice(config.dg_ring_choice) if config.dg_ring_choice else None
        #: the same on whole scans of coarse rings (``config.dg_coarse_choice``), or None
        self.coarse_choice = FillChoice(config.dg_coarse_choice) if config.dg_coarse_choice else None
        #: the same on whole scans of fine rings (``config.dg_fine_choice``: a 128-beam LiDAR's), or None
        self.fine_choice = FillChoice(config.dg_fine_choice) if config.dg_fine_choice else None

    def forward(self, sparse: torch.Tensor, dense: bool = False) -> torch.Tensor:
        """``dense=True``: ``sparse`` has a depth > 0 at every pixel (SG's answer); the encoder then
        skips the fills, whose answer there is the input itself (same result, bit for bit)."""
        # the depth heads answer in fp32; under reduced precision DG computes in its own dtype
        weight = self.head.conv.weight
        encode = self.encoder.dense if dense else self.encoder
        encoded = encode(sparse.to(weight.dtype), layout_of(weight))
        return self.head(self.feature_parts(encoded.x), encoded)


class DepthModel(nn.Module):
    """The paper's model G: ``estimate = DG(SG(rgb))``, ``complete = DG(sparse)``.

    With ``config.arch == "single"`` (the paper's SN ablation) there is no DG: one
    SG-shaped network regresses dense depth directly and ``complete`` is unavailable.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.sg = SparseGenerator(config)
        self.dg = DenseGenerator(config) if config.arch == "full" else None

    @property
    def can_complete(self) -> bool:
        return self.dg is not None

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Training forward: ``(SG(rgb), G(rgb))``, both ``B x 1 x H x W`` metres."""
        sparse = self.sg(rgb)  # > 0 at every pixel (DepthHead's bounds)
        dense = self.dg(sparse, dense=True) if self.dg is not None else sparse
        return sparse, dense

    def estimate(self, rgb: torch.Tensor) -> torch.Tensor:
        """Monocular depth: ``B x 3 x H x W`` RGB in [0, 1] -> ``B x 1 x H x W`` metres."""
        sparse = self.sg(rgb)  # > 0 at every pixel (DepthHead's bounds)
        return self.dg(sparse, dense=True) if self.dg is not None else sparse

    def complete(self, sparse: torch.Tensor) -> torch.Tensor:
        """Depth completion: ``B x 1 x H x W`` sparse metres (0 = none) -> dense metres."""
        if self.dg is None:
            raise RuntimeError("a single-network ('single' arch) model has no dense generator to complete with")
        return self.dg(sparse)


class Discriminator(nn.Module):
    """Conditional DCGAN-style discriminator D(x, y): (RGB, depth) -> patch logits.

    Stride-2 4x4 convolutions; every layer but the first has BatchNorm; LeakyReLU(0.2)
    throughout (Radford et al.). Output ``B x 1 x h x w`` raw logits (real > 0).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        layers: list[nn.Module] = [
            nn.Conv2d(4, config.disc_width, 4, stride=2, padding=1),
            nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
        ]
        width = config.disc_width
        for _ in range(config.disc_layers - 1):
            out = min(width * 2, 8 * config.disc_width)
            layers.append(ConvBNAct(width, out, stride=2, kernel=4))
            width = out
        layers.append(nn.Conv2d(width, 1, 3, padding=1))
        self.net = nn.Sequential(*layers)
        self.max_depth_m = config.max_depth_m

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([rgb * 2.0 - 1.0, depth / self.max_depth_m * 2.0 - 1.0], dim=1))
