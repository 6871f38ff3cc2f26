"""The networks, as pure ``nn.Module``s: no file access, no device choice, no inference mode.

Names follow the paper (Atapour-Abarghouei & Breckon, 3DV 2019, section 3):

* **SG**, the *sparse generator*: RGB image -> sparse depth ``y_s`` (pixels a LiDAR would not
  measure are pushed towards 0). Encoder/decoder; every layer is conv + BatchNorm +
  LeakyReLU(0.2); a skip connection joins every pair of corresponding encoder/decoder layers.
* **DG**, the *dense generator*: sparse depth -> dense depth ``y_d``. Same shape as SG, but each
  encoder layer is a residual block. Its only input is depth (0 = no measurement), so it
  completes LiDAR scans on its own, with no RGB. The paper's DG reads the sparse channel as it
  is (``dg_input="sparse"``); ``dg_input="fill"`` first fills it with :func:`pyramid_fill` and
  predicts a residual on that fill, which makes it indifferent to the input's density.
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

LEAKY_SLOPE = 0.2
#: initial output of SG and DG as a fraction of max_depth_m (15 m for 80 m, near the median scan return); see DepthHead
INIT_DEPTH_FRACTION = 0.1875
#: a fill-input DG sees [pyramid fill, row/column fill, validity mask, fill level]
FILL_INPUT_CHANNELS = 4
#: a fill-input DG's residual is ``conv * max_depth_m * RESIDUAL_SCALE`` (a unit conv output = 8 m at 80 m)
RESIDUAL_SCALE = 0.1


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


def pyramid_fill(sparse: torch.Tensor, levels: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Fill every pixel from the measurements nearby: the coarse-to-fine push-pull of a depth map.

    Level ``l`` averages the valid pixels of each ``2**l x 2**l`` block; a pixel takes the
    finest level at which its block holds a measurement (measured pixels keep their value),
    coarse levels being upsampled bilinearly so the fill is smooth where it is far from any
    return. The result depends on where the returns are, not on how many there are.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none; H and W multiples of ``2**levels``.
        levels: coarsest level.

    Returns:
        ``(fill B x 1 x H x W metres, level B x 1 x H x W in [0, 1])``: the fill, and the level
        it came from divided by ``levels`` (0 at a measurement; a proxy of the distance to the
        nearest return). Pixels of an image with no measurement at all get 0 and level 1.
    """
    valid = (sparse > 0).to(sparse.dtype)
    sums, weights = [sparse * valid], [valid]
    for _ in range(levels):
        sums.append(nn.functional.avg_pool2d(sums[-1], 2) * 4)
        weights.append(nn.functional.avg_pool2d(weights[-1], 2) * 4)
    fill = sums[-1] / weights[-1].clamp(min=1e-6)
    found = (weights[-1] > 0).to(sparse.dtype)
    level = torch.full_like(fill, float(levels))
    for index in range(levels - 1, -1, -1):
        here = (weights[index] > 0).to(sparse.dtype)
        up_fill = nn.functional.interpolate(fill, scale_factor=2, mode="bilinear", align_corners=False)
        up_found = nn.functional.interpolate(found, scale_factor=2, mode="nearest")
        up_level = nn.functional.interpolate(level, scale_factor=2, mode="nearest")
        # bilinear upsampling mixes in empty coarse blocks (value 0): renormalise by the found mask
        up_norm = nn.functional.interpolate(found, scale_factor=2, mode="bilinear", align_corners=False)
        up_fill = up_fill / up_norm.clamp(min=1e-6) * up_found
        value = sums[index] / weights[index].clamp(min=1e-6)
        fill = here * value + (1 - here) * up_fill
        level = here * index + (1 - here) * up_level
        found = torch.maximum(here, up_found)
    return fill, level / levels


def _positions(like: torch.Tensor, dim: int) -> torch.Tensor:
    """0, 1, 2, ... along ``dim``, in ``like``'s shape (int64).

    From a running sum rather than ``arange(size)``: in a traced or exported graph the sizes
    then follow the input instead of being frozen at the example's.
    """
    return torch.cumsum(torch.ones_like(like, dtype=torch.int64), dim=dim) - 1


def _neighbour_returns(valid: torch.Tensor, index: torch.Tensor, dim: int):
    """Position of the last return at or before, and of the first at or after, each pixel along ``dim``.

    ``-1`` where there is none before, the line length where there is none after. Built from a
    running count of the returns and a rank -> position table (cumsum, scatter, gather), which
    every export target has (ONNX has no running maximum); every size comes from tensors.
    """
    count = torch.cumsum(valid.to(torch.int64), dim=dim)  # returns at or before each pixel; a return's rank
    size = index.amax(dim=dim, keepdim=True) + 1  # the line length, as a tensor
    # slot 0: none before; slots 1..n: the n returns' positions; the rest: none after (size)
    table = torch.cat([index, index.narrow(dim, 0, 1), index.narrow(dim, 0, 1)], dim=dim)
    slot = _positions(table, dim)
    table = torch.zeros_like(table) + size
    # pixels without a return write into the last slot, which is reset to "none after" below
    table = torch.scatter(table, dim, torch.where(valid, count, size + 1), index)
    table = torch.where(slot == 0, torch.full_like(table, -1), torch.where(slot == size + 1, size, table))
    before = torch.gather(table, dim, count)
    after = torch.gather(table, dim, count + (~valid).to(torch.int64))
    return before, after, size


def line_interpolation(depth: torch.Tensor, dim: int) -> torch.Tensor:
    """Linear interpolation along ``dim`` between the measurements of each line; 0 outside them.

    A pixel between two returns of its row (``dim=-1``) or column (``dim=-2``) gets the
    linear blend of the two; pixels before the first or after the last return stay 0.

    Args:
        depth: ``B x 1 x H x W`` metres, 0 = none.
    """
    valid = depth > 0
    index = _positions(depth, dim)
    before, after, size = _neighbour_returns(valid, index, dim)
    inside = (before >= 0) & (after < size)
    low = torch.gather(depth, dim, before.clamp(min=0))
    high = torch.gather(depth, dim, torch.minimum(after, size - 1))
    span = (after - before).clamp(min=1).to(depth.dtype)
    weight = (index - before).to(depth.dtype) / span
    blend = low + (high - low) * weight
    return torch.where(valid, depth, torch.where(inside, blend, torch.zeros_like(depth)))


def rowcol_fill(depth: torch.Tensor) -> torch.Tensor:
    """Separable interpolation: along rows between returns, then along columns (0 where neither reaches)."""
    return line_interpolation(line_interpolation(depth, -1), -2)


class DenseGenerator(UNet):
    """DG: ``B x 1 x H x W`` sparse depth in metres (0 = none) -> dense depth in metres.

    ``config.dg_input == "sparse"``: the paper's DG, the sparse channel in, depth out.
    ``"fill"``: the input is ``[pyramid fill, row/column fill, validity mask, fill level]`` and
    the output is the pyramid fill plus a learned residual (zero at initialisation, so a new DG
    already answers the pyramid fill). The row/column fill (:func:`rowcol_fill`, pixels it does
    not reach taking the pyramid fill) is the strongest classical completion where scan lines
    are dense along the row; the network learns where to trust which.
    """

    def __init__(self, config: ModelConfig):
        fill_input = config.dg_input == "fill"
        super().__init__(FILL_INPUT_CHANNELS if fill_input else 1, config, residual=True,
                         init_depth_m=INIT_DEPTH_FRACTION * config.max_depth_m)
        self.fill_input = fill_input
        self.max_depth_m = config.max_depth_m
        self.min_depth_m = config.min_depth_m
        self.levels = config.num_levels
        if self.fill_input:  # the head's conv gives the residual (its bounded sigmoid output is not used)
            nn.init.zeros_(self.head.conv.weight)
            nn.init.zeros_(self.head.conv.bias)

    def forward(self, sparse: torch.Tensor) -> torch.Tensor:
        # the depth heads answer in fp32; under reduced precision DG computes in its own dtype
        sparse = sparse.to(self.head.conv.weight.dtype)
        if not self.fill_input:
            return super().forward(sparse / self.max_depth_m)
        fill, level = pyramid_fill(sparse.float(), self.levels)
        lines = rowcol_fill(sparse.float())
        lines = torch.where(lines > 0, lines, fill)
        x = torch.cat([fill / self.max_depth_m, lines / self.max_depth_m, (sparse > 0).float(), level], dim=1)
        x = x.to(sparse.dtype)
        features = self._features(x)
        residual = self.head.conv(features).float() * self.max_depth_m * RESIDUAL_SCALE
        return (fill + residual).clamp(self.min_depth_m, self.max_depth_m)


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
