"""The networks, as pure ``nn.Module``s: no file access, no device choice, no inference mode.

Names follow the paper (Atapour-Abarghouei & Breckon, 3DV 2019, section 3):

* **SG**, the *sparse generator*: RGB image -> sparse depth ``y_s`` (pixels a LiDAR would not
  measure are pushed towards 0). Encoder/decoder; every layer is conv + BatchNorm +
  LeakyReLU(0.2); a skip connection joins every pair of corresponding encoder/decoder layers.
* **DG**, the *dense generator*: sparse depth -> dense depth ``y_d``. Same shape as SG, but each
  encoder layer is a residual block. Its only input is depth (0 = no measurement), so it
  completes LiDAR scans on its own, with no RGB. The paper's DG reads the sparse channel as it
  is (``dg_input="sparse"``); ``dg_input="fill"`` first fills it with
  :func:`~depthcli.fills.pyramid_fill` and predicts a residual on that fill, which makes it
  indifferent to the input's density; ``dg_input="lines"`` adds what lies along the pixel's
  row and column (:func:`~depthcli.fills.line_channels`), ``"snap"`` also lets DG take one of
  those line fills as it is; ``dg_input="gate"`` weighs several classical fills per
  pixel (:func:`~depthcli.fills.gate_candidates`) and corrects their blend.
* **D_S / D_R**, conditional DCGAN-style discriminators that see (RGB, depth) pairs; used only
  by training.

Tensors: RGB is ``B x 3 x H x W`` float in [0, 1]; depth is ``B x 1 x H x W`` metres. H and W
must be multiples of ``config.stride`` (the inference wrapper pads and crops).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import ModelConfig
from .fills import GATE_CANDIDATES, carry_up, gate_candidates, line_channels, pyramid_fill, rowcol_fill

LEAKY_SLOPE = 0.2
#: initial output of SG and DG as a fraction of max_depth_m (15 m for 80 m, near the median scan return); see DepthHead
INIT_DEPTH_FRACTION = 0.1875
#: a fill-input DG sees [pyramid fill, row/column fill, validity mask, fill level]
FILL_INPUT_CHANNELS = 4
#: a lines-input DG sees those and, per axis, the linear and nearer-return fill and the span (:func:`line_channels`)
LINES_INPUT_CHANNELS = FILL_INPUT_CHANNELS + 6
#: the line fills a lines DG may snap to (row, row nearest, column, column nearest)
LINE_FILLS = 4
#: their initial logit against the residual answer's 0: a new snap DG answers ~99 % fill + residual
SNAP_INIT_LOGIT = -6.0
#: the snap logits are ``conv * SNAP_LOGIT_SCALE``, so that they move as fast as the residual does
SNAP_LOGIT_SCALE = 10.0
#: a fill-input DG's residual is ``conv * max_depth_m * RESIDUAL_SCALE`` (a unit conv output = 8 m at 80 m)
RESIDUAL_SCALE = 0.1
#: a gated DG sees [log pyramid fill, log ratio of every other candidate to it, fill level, row / column span, mask]
GATE_INPUT_CHANNELS = len(GATE_CANDIDATES) + 4
#: a gated DG's correction is a factor ``exp(GATE_LOG_RESIDUAL * conv)`` on the blend (a unit conv output = x1.105)
GATE_LOG_RESIDUAL = 0.1
#: a column without a return of its own takes its top from the returns this many columns aside (fills.scan_top)
SCAN_TOP_COLUMNS = 16
#: initial logit of the pyramid fill (the others start at 0): a new gated DG answers ~0.94 pyramid + 0.06 the rest
GATE_INIT_LOGIT = 4.5


class ConvBNAct(nn.Sequential):
    """3x3 (or k x k) convolution + BatchNorm + LeakyReLU(0.2)."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1, kernel: int = 3, act: bool = True):
        super().__init__(
            nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2, bias=False),
            nn.BatchNorm2d(out_ch),
            nn.LeakyReLU(LEAKY_SLOPE, inplace=True) if act else nn.Identity(),
        )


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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        unit = torch.sigmoid(self.conv(x).float())
        return self.min_depth_m + (self.max_depth_m - self.min_depth_m) * unit


class UNet(nn.Module):
    """Encoder/decoder with a skip connection between every pair of corresponding layers.

    Encoder layer i works at 1/2**(i+1) of the input resolution (each one halves it, as in
    pix2pix). The decoder upsamples bilinearly (no checkerboard artefacts), concatenates the
    encoder features of the same resolution and fuses them with conv + BatchNorm +
    LeakyReLU. The full-resolution head sees the upsampled features and the network input
    itself, so fine input detail (e.g. individual LiDAR returns) reaches the output.

    Args:
        in_ch: input channels.
        residual: encoder layers are residual blocks (DG) instead of single conv layers (SG).
    """

    def __init__(self, in_ch: int, config: ModelConfig, residual: bool, init_depth_m: float):
        super().__init__()
        widths = config.widths()
        block = ResidualBlock if residual else ConvBNAct
        ins = [in_ch] + widths[:-1]
        self.down = nn.ModuleList(block(ins[i], widths[i], stride=2) for i in range(config.num_levels))
        self.up = nn.ModuleList(
            ConvBNAct(widths[i + 1] + widths[i], widths[i]) for i in reversed(range(config.num_levels - 1))
        )
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.head = DepthHead(widths[0] + in_ch, config.min_depth_m, config.max_depth_m, init_depth_m)

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        """The head's input: decoder features at full resolution, concatenated with ``x``."""
        skips = []
        y = x
        for layer in self.down:
            y = layer(y)
            skips.append(y)
        y = skips.pop()
        for layer in self.up:
            y = layer(torch.cat([self.upsample(y), skips.pop()], dim=1))
        return torch.cat([self.upsample(y), x], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self._features(x))


class SparseGenerator(UNet):
    """SG: ``B x 3 x H x W`` RGB in [0, 1] -> ``B x 1 x H x W`` depth in metres, DG's input.

    Trained against the sparse target ``y_s`` (paper eq. 1); with ``--sg-loss returns`` (the
    default) only where the scan has returns, so it answers a depth at every pixel.
    """

    def __init__(self, config: ModelConfig):
        super().__init__(3, config, residual=False, init_depth_m=INIT_DEPTH_FRACTION * config.max_depth_m)
        self.lowpass = GaussianBlur(config.rgb_lowpass_px, channels=3) if config.rgb_lowpass_px > 0 else None

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        if self.lowpass is not None:
            rgb = self.lowpass(rgb)
        return super().forward(rgb * 2.0 - 1.0)


class GaussianBlur(nn.Module):
    """A fixed separable Gaussian blur (``sigma`` pixels, radius ``ceil(3 sigma)``, reflected borders).

    The kernel is a buffer computed from ``sigma``, so it is not in the state dict: checkpoints
    stay loadable whatever ``rgb_lowpass_px`` their config has.
    """

    def __init__(self, sigma: float, channels: int):
        super().__init__()
        radius = max(1, math.ceil(3.0 * sigma))
        x = torch.arange(-radius, radius + 1, dtype=torch.float32)
        kernel = torch.exp(-0.5 * (x / sigma) ** 2)
        kernel = (kernel / kernel.sum()).repeat(channels, 1, 1, 1)  # C x 1 x 1 x K
        self.register_buffer("row", kernel, persistent=False)
        self.register_buffer("column", kernel.transpose(2, 3).contiguous(), persistent=False)
        self.radius, self.channels = radius, channels

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        r = self.radius
        image = nn.functional.pad(image, (r, r, r, r), mode="reflect")
        image = nn.functional.conv2d(image, self.row.to(image.dtype), groups=self.channels)
        return nn.functional.conv2d(image, self.column.to(image.dtype), groups=self.channels)


class DenseGenerator(UNet):
    """DG: ``B x 1 x H x W`` sparse depth in metres (0 = none) -> dense depth in metres.

    ``config.dg_input == "sparse"``: the paper's DG, the sparse channel in, depth out.
    ``"fill"``: the input is ``[pyramid fill, row/column fill, validity mask, fill level]`` and
    the output is the pyramid fill plus a learned residual (zero at initialisation, so a new DG
    already answers the pyramid fill). The row/column fill (:func:`rowcol_fill`, pixels it does
    not reach taking the pyramid fill) is the strongest classical completion where scan lines
    are dense along the row; the network learns where to trust which.
    ``"lines"``: as ``"fill"``, with six more input channels from :func:`line_channels`: along
    the row and along the column, the linear and the nearer-return fill and how far apart the
    two returns are. Their weights start at 0, so a fill DG warm-starts a lines DG exactly.
    ``"snap"``: as ``"lines"``, and a second head answers per pixel a softmax weight for the
    residual answer and for each of those four line fills, so that DG can take a fill between
    two returns of one laser ring as it is, where it is nearly exact. The snaps start at
    weight ~0.25 % each.
    ``"gate"``: the network sees the classical fills of :func:`gate_candidates` (log depths,
    each relative to the pyramid fill, so nothing depends on the scene's scale or the input's
    density) with their geometry, and answers per pixel a softmax weight for each fill and a
    multiplicative correction of the blend. Where every candidate agrees (a measurement, or a
    dense input such as SG's output) only the correction acts.
    """

    def __init__(self, config: ModelConfig):
        in_ch = {"sparse": 1, "fill": FILL_INPUT_CHANNELS, "lines": LINES_INPUT_CHANNELS, "snap": LINES_INPUT_CHANNELS,
                 "gate": GATE_INPUT_CHANNELS}[config.dg_input]
        super().__init__(in_ch, config, residual=True, init_depth_m=INIT_DEPTH_FRACTION * config.max_depth_m)
        self.dg_input = config.dg_input
        self.max_depth_m = config.max_depth_m
        self.min_depth_m = config.min_depth_m
        self.levels = config.num_levels
        if self.dg_input == "gate":  # one logit per candidate + the correction; the sigmoid head is not used
            self.head.conv = nn.Conv2d(self.head.conv.in_channels, len(GATE_CANDIDATES) + 1, 3, padding=1)
            nn.init.zeros_(self.head.conv.bias)
            nn.init.constant_(self.head.conv.bias[:1], GATE_INIT_LOGIT)
        if self.dg_input != "sparse":  # the head's conv gives the residual (its bounded sigmoid output is not used)
            nn.init.zeros_(self.head.conv.weight)
        if self.dg_input in ("fill", "lines", "snap"):
            nn.init.zeros_(self.head.conv.bias)
        if self.dg_input == "snap":  # one logit per line fill against the residual answer's 0
            self.snap = nn.Conv2d(self.head.conv.in_channels, LINE_FILLS, 3, padding=1)
            nn.init.zeros_(self.snap.weight)
            nn.init.constant_(self.snap.bias, SNAP_INIT_LOGIT / SNAP_LOGIT_SCALE)

    def forward(self, sparse: torch.Tensor) -> torch.Tensor:
        # the depth heads answer in fp32; under reduced precision DG computes in its own dtype
        sparse = sparse.to(self.head.conv.weight.dtype)
        if self.dg_input == "sparse":
            return super().forward(sparse / self.max_depth_m)
        if self.dg_input == "gate":
            return self._gated(sparse)
        if self.dg_input == "snap":
            return self.snap_parts(sparse)[0]
        fill, _, features = self._filled(sparse)
        return self._bounded(fill + self._residual(features), fill, sparse)

    def snap_parts(self, sparse: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A snap DG's answer and the choice behind it (training reads the choice).

        Returns:
            ``(depth B x 1 x H x W, candidates B x 5 x H x W metres, logits B x 5 x H x W)``: the
            candidates are the residual answer, then the four line fills; ``depth`` is their
            blend by ``softmax(logits)``, bounded.
        """
        sparse = sparse.to(self.head.conv.weight.dtype)
        fill, depths, features = self._filled(sparse)
        logits = self.snap(features).float() * SNAP_LOGIT_SCALE
        logits = torch.cat([torch.zeros_like(logits[:, :1]), logits], dim=1)
        candidates = torch.cat([fill + self._residual(features), depths], dim=1)
        blend = (torch.softmax(logits, dim=1) * candidates).sum(dim=1, keepdim=True)
        return self._bounded(blend, fill, sparse), candidates, logits

    def _filled(self, sparse: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Fills -> U-Net: ``(pyramid fill, line fills B x 4 (lines / snap DG; else the fill), head features)``."""
        fill, level = pyramid_fill(sparse.float(), self.levels)
        lines = rowcol_fill(sparse.float())
        lines = torch.where(lines > 0, lines, fill)
        x = torch.cat([fill / self.max_depth_m, lines / self.max_depth_m, (sparse > 0).float(), level], dim=1)
        depths = fill
        if self.dg_input in ("lines", "snap"):
            depths, spans = line_channels(sparse.float(), fill)
            x = torch.cat([x, depths / self.max_depth_m, spans], dim=1)
        return fill, depths, self._features(x.to(sparse.dtype))

    def _residual(self, features: torch.Tensor) -> torch.Tensor:
        """The fill DGs' correction of the pyramid fill, metres."""
        return self.head.conv(features).float() * self.max_depth_m * RESIDUAL_SCALE

    def _bounded(self, depth: torch.Tensor, fill: torch.Tensor, sparse: torch.Tensor) -> torch.Tensor:
        """``depth`` clamped to ``[min_depth_m, max(max_depth_m, fill)]``, and carried upwards above the scan.

        A completion of a scan with returns past 80 m (the HDL-64E reaches ~120 m) may answer
        up to the pyramid fill of those returns; everywhere else the bound is max_depth_m.
        Above the scan's top ring (:func:`~depthcli.fills.scan_top`) DG has neither evidence
        nor training: each column there repeats DG's answer at its top row (IP-Basic's upward
        extension, :func:`~depthcli.fills.carry_up`), and takes the pyramid fill where no
        return lies within reach.
        """
        bounded = torch.minimum(depth.clamp(min=self.min_depth_m), fill.clamp(min=self.max_depth_m))
        return carry_up(bounded, sparse, fill.clamp(min=self.min_depth_m), SCAN_TOP_COLUMNS)

    def _gated(self, sparse: torch.Tensor) -> torch.Tensor:
        """Fills -> log-relative features -> U-Net -> per-pixel weights and correction -> depth."""
        candidates, geometry = gate_candidates(sparse.float(), self.levels)
        log_depth = torch.log(candidates.clamp(min=self.min_depth_m, max=self.max_depth_m))
        x = torch.cat([log_depth[:, :1] / math.log(self.max_depth_m), log_depth[:, 1:] - log_depth[:, :1], geometry], dim=1)
        out = self.head.conv(self._features(x.to(sparse.dtype))).float()
        weights = torch.softmax(out[:, :-1], dim=1)
        blend = (weights * candidates).sum(dim=1, keepdim=True)
        corrected = blend * torch.exp(GATE_LOG_RESIDUAL * out[:, -1:])
        return self._bounded(corrected, candidates[:, :1], sparse)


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
        sparse = self.sg(rgb)
        dense = self.dg(sparse) if self.dg is not None else sparse
        return sparse, dense

    def estimate(self, rgb: torch.Tensor) -> torch.Tensor:
        """Monocular depth: ``B x 3 x H x W`` RGB in [0, 1] -> ``B x 1 x H x W`` metres."""
        sparse = self.sg(rgb)
        return self.dg(sparse) if self.dg is not None else sparse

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


class FeatureDiscriminator(nn.Module):
    """D_F: SG encoder features ``B x C x h x w`` -> patch logits ``B x 1 x h x w`` (synthetic > 0).

    Two 3 x 3 conv + BatchNorm + LeakyReLU layers at the features' resolution and a 1 x 1 conv:
    a patch classifier of the domain, for feature-level adversarial alignment of SG's encoder
    (T2Net, Zheng et al. 2018; GASDA, Zhao et al. 2019). Used in training only.
    """

    def __init__(self, in_ch: int, width: int = 64):
        super().__init__()
        self.net = nn.Sequential(ConvBNAct(in_ch, width), ConvBNAct(width, width), nn.Conv2d(width, 1, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)
