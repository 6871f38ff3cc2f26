"""The fills as they were before their passes were fused (commit e9f808a): the reference of test_same_outputs.py.

Only the functions that changed, and those calling them, are here; ``scan_top``, ``carry_up`` and
``LineNeighbours`` did not change and come from ``depthcli.fills`` itself (``carry_up`` has gained its
``widen`` option since, tested in test_fills.py; at 0 it is that commit's).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from depthcli.fills import LineNeighbours, carry_up, scan_top  # noqa: F401  (as in e9f808a)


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


def line_neighbours(depth: torch.Tensor, dim: int) -> LineNeighbours:
    """The nearest measurements before and after each pixel of ``depth`` (``B x 1 x H x W``, 0 = none) along ``dim``."""
    valid = depth > 0
    index = _positions(depth, dim)
    before, after, size = _neighbour_returns(valid, index, dim)
    inside = (before >= 0) & (after < size)
    low = torch.gather(depth, dim, before.clamp(min=0))
    high = torch.gather(depth, dim, torch.minimum(after, size - 1))
    span = (after - before).clamp(min=1).to(depth.dtype)
    weight = (index - before).to(depth.dtype) / span
    return LineNeighbours(valid, inside, low, high, weight, span)


def _on_line(lines: LineNeighbours, depth: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """``depth`` at measurements, ``value`` between two of them, 0 outside."""
    return torch.where(lines.valid, depth, torch.where(lines.inside, value, torch.zeros_like(depth)))


def _linear(lines: LineNeighbours, depth: torch.Tensor) -> torch.Tensor:
    """The linear blend of the two measurements around each pixel (see :func:`line_interpolation`)."""
    return _on_line(lines, depth, lines.low + (lines.high - lines.low) * lines.weight)


def line_interpolation(depth: torch.Tensor, dim: int) -> torch.Tensor:
    """Linear interpolation along ``dim`` between the measurements of each line; 0 outside them.

    A pixel between two returns of its row (``dim=-1``) or column (``dim=-2``) gets the
    linear blend of the two; pixels before the first or after the last return stay 0.

    Args:
        depth: ``B x 1 x H x W`` metres, 0 = none.
    """
    return _linear(line_neighbours(depth, dim), depth)


def rowcol_fill(depth: torch.Tensor) -> torch.Tensor:
    """Separable interpolation: along rows between returns, then along columns (0 where neither reaches)."""
    return line_interpolation(line_interpolation(depth, -1), -2)


#: spans (pixels between the two measurements around a pixel) are fed as log1p(span) / log1p(this)
SPAN_SCALE_PX = 255.0


def line_channels(sparse: torch.Tensor, fallback: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per axis (row, then column): the linear and the nearer-return fill, and the span between the returns.

    A scan's returns lie on laser rings that run along image rows: where a pixel sits between
    two returns of its own ring a few pixels apart, the row fill is nearly exact, and where the
    two are far apart or disagree it is not. These channels let a DG tell the two apart.

    Returns:
        ``(depths B x 4 x H x W metres: row, row_nearest, column, column_nearest, each
        ``fallback`` where its line does not reach; spans B x 2 x H x W: log1p(span) /
        log1p(SPAN_SCALE_PX) between returns, 0 at a return and where the line does not reach)``.
    """
    depths, spans = [], []
    for dim in (-1, -2):
        lines = line_neighbours(sparse, dim)
        for value in (_linear(lines, sparse), _nearest(lines, sparse)):
            depths.append(torch.where(value > 0, value, fallback))
        spans.append(_span(lines))
    return torch.cat(depths, dim=1), torch.cat(spans, dim=1)


def _nearest(lines: LineNeighbours, depth: torch.Tensor) -> torch.Tensor:
    """The nearer (in the image) of the two measurements around each pixel; 0 outside them."""
    return _on_line(lines, depth, torch.where(lines.weight <= 0.5, lines.low, lines.high))


def _span(lines: LineNeighbours) -> torch.Tensor:
    """``log1p(span) / log1p(SPAN_SCALE_PX)`` between two measurements, 0 at one and outside them."""
    span = torch.log1p(lines.span) / math.log1p(SPAN_SCALE_PX)
    return torch.where(lines.inside & ~lines.valid, span, torch.zeros_like(span))
