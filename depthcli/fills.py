"""Classical completions of a sparse depth map, in torch: the inputs of the fill and snap DGs.

All take ``B x 1 x H x W`` metres with 0 = no measurement, are element-wise or pooling
operations with no learned parameters of their own (:func:`chosen_fill` is given a small
network's weights as tensors) and export to TorchScript and ONNX: every size comes from the
input tensors.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn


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
    for _ in range(levels):  # sums and weights pooled together, one pass per level
        pooled = nn.functional.avg_pool2d(torch.cat([sums[-1], weights[-1]], dim=1), 2) * 4
        sums.append(pooled[:, :1])
        weights.append(pooled[:, 1:])
    fill = sums[-1] / weights[-1].clamp(min=1e-6)
    found = (weights[-1] > 0).to(sparse.dtype)
    level = torch.full_like(fill, float(levels))
    for index in range(levels - 1, -1, -1):
        here = weights[index] > 0
        # one bilinear pass for the fill and its found mask, one nearest pass for the mask and the level;
        # bilinear upsampling mixes in empty coarse blocks (value 0): renormalised by the found mask
        up_bilinear = nn.functional.interpolate(torch.cat([fill, found], dim=1), scale_factor=2, mode="bilinear",
                                                align_corners=False)
        up_nearest = nn.functional.interpolate(torch.cat([found, level], dim=1), scale_factor=2, mode="nearest")
        up_found, up_level = up_nearest[:, :1], up_nearest[:, 1:]
        up_fill = up_bilinear[:, :1] / up_bilinear[:, 1:].clamp(min=1e-6) * up_found
        # a measured block keeps its mean (at full resolution the sum over a weight of 1: the return itself)
        value = sums[index] if index == 0 else sums[index] / weights[index].clamp(min=1e-6)
        fill = torch.where(here, value, up_fill)
        level = torch.where(here, float(index), up_level)
        if index:
            found = torch.maximum(here.to(sparse.dtype), up_found)
    return fill, level / levels


def scan_top(sparse: torch.Tensor, columns: int) -> torch.Tensor:
    """The first row at which a scan says anything, per column: its top return, or a neighbour's.

    A LiDAR sees nothing above its top ring, so a DG has no evidence there (and no training
    target: every held-out return lies on a ring). A column's top is the highest return within
    ``columns`` columns of it, so that a column with no return of its own (a gap in the ring:
    sky, glass) borrows its neighbours'.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none.

    Returns:
        ``B x 1 x 1 x W`` int64 row index; H where no return lies within reach. A dense input
        (SG's output) has its top at row 0.
    """
    return _scan_top(sparse, _positions(sparse, -2), columns)


def _scan_top(sparse: torch.Tensor, rows: torch.Tensor, columns: int) -> torch.Tensor:
    """:func:`scan_top`, given ``rows`` (each pixel's row index, as :func:`_positions` gives it)."""
    first = torch.where(sparse > 0, rows, rows.amax(dim=-2, keepdim=True) + 1).amin(dim=-2, keepdim=True)
    # pooled in fp32, where row indices are exact (bf16 rounds integers above 256)
    spread = -nn.functional.max_pool2d(-first.float(), (1, 2 * columns + 1), stride=1, padding=(0, columns))
    return spread.round().to(torch.int64)


#: :func:`carry_up`'s widest horizontal mean above a scan's top: columns on either side
ABOVE_TOP_WIDEST = 64


def carry_up(depth: torch.Tensor, sparse: torch.Tensor, fallback: torch.Tensor, columns: int,
             widen: float = 0.0) -> torch.Tensor:
    """``depth`` from each column's :func:`scan_top` down, and above it what the top row says.

    IP-Basic's upward extension. With ``widen`` 0 each column repeats its top row's depth: every
    step of the top row (a tree beside a far facade) runs as a streak to the image's top. With
    ``widen`` > 0 a pixel ``d`` rows above its column's top takes the geometric mean of the top
    row's depths within ``round(widen * d)`` columns on either side (at most
    :data:`ABOVE_TOP_WIDEST`): the same depth just above the top, a smooth continuation further
    up. Columns with no return within ``columns`` columns take ``fallback``; all maps are
    ``B x 1 x H x W``.
    """
    rows = _positions(depth, -2)
    top = _scan_top(sparse, rows, columns)
    last = rows.amax(dim=-2, keepdim=True)
    has_top = top <= last
    at_top = torch.gather(depth, -2, torch.minimum(top, last))
    if widen > 0:
        above = _widening_mean(at_top, has_top, (top - rows).clamp(min=0), widen, fallback)
    else:
        above = torch.where(has_top, at_top, fallback)
    return torch.where(rows >= top, depth, above)


def _widening_mean(at_top: torch.Tensor, has_top: torch.Tensor, rows_above: torch.Tensor, widen: float,
                   fallback: torch.Tensor) -> torch.Tensor:
    """:func:`carry_up`'s continuation: per pixel the geometric mean of ``at_top`` (``B x 1 x 1 x W``, the
    top row's depths; only where ``has_top``) within ``round(widen * rows_above)`` columns of it;
    ``fallback`` in columns without a top of their own. The means of every reach (0 ..
    :data:`ABOVE_TOP_WIDEST`) come from running sums along the row (fp64: exact over thousands of
    columns), one row of means per reach; each pixel then looks up its reach's."""
    valid = has_top.double()
    logs = torch.where(has_top, torch.log(at_top.double().clamp(min=1e-6)), torch.zeros_like(valid))
    zero = torch.zeros_like(valid[..., :1])
    sums = torch.cat([zero, logs.cumsum(-1)], dim=-1)  # B x 1 x 1 x (W + 1)
    counts = torch.cat([zero, valid.cumsum(-1)], dim=-1)
    cols = _positions(at_top, -1)  # 1 x 1 x 1 x W
    reaches = torch.arange(ABOVE_TOP_WIDEST + 1, device=at_top.device).view(1, 1, -1, 1)
    lo = (cols - reaches).clamp(min=0)  # 1 x 1 x (WIDEST + 1) x W
    hi = torch.minimum(cols + reaches + 1, cols.amax(dim=-1, keepdim=True) + 1)
    lo, hi = lo.expand(at_top.shape[0], -1, -1, -1), hi.expand(at_top.shape[0], -1, -1, -1)
    rows_of = (-1, -1, ABOVE_TOP_WIDEST + 1, -1)
    total = torch.gather(sums.expand(rows_of), -1, hi) - torch.gather(sums.expand(rows_of), -1, lo)
    count = torch.gather(counts.expand(rows_of), -1, hi) - torch.gather(counts.expand(rows_of), -1, lo)
    means = torch.exp(total / count.clamp(min=1))  # B x 1 x (WIDEST + 1) x W; a column with a top counts itself
    reach = torch.round(rows_above.double() * widen).clamp(max=ABOVE_TOP_WIDEST).to(torch.int64)
    return torch.where(has_top, torch.gather(means, -2, reach).to(at_top.dtype), fallback)


def _positions(like: torch.Tensor, dim: int) -> torch.Tensor:
    """0, 1, 2, ... along ``dim`` (int64), of size 1 along every other dim: it broadcasts to ``like``.

    From a running sum rather than ``arange(size)``: in a traced or exported graph the sizes
    then follow the input instead of being frozen at the example's. One line, not a map: the
    fills read it many times, and a full int64 map per use was a large share of their time.
    """
    line = like
    for other in range(like.dim()):
        if other != dim % like.dim():
            line = line.narrow(other, 0, 1)
    return torch.cumsum(torch.ones_like(line, dtype=torch.int64), dim=dim) - 1


def _neighbour_returns(valid: torch.Tensor, index: torch.Tensor, dim: int):
    """Position of the last return at or before, and of the first at or after, each pixel along ``dim``.

    ``-1`` where there is none before, the line length where there is none after. Built from a
    running count of the returns and a rank -> position table (cumsum, scatter, gather), which
    every export target has (ONNX has no running maximum); every size comes from tensors.
    """
    count = torch.cumsum(valid.to(torch.int64), dim=dim)  # returns at or before each pixel; a return's rank
    size = index.amax(dim=dim, keepdim=True) + 1  # the line length, as a tensor
    # slot 0: none before (-1); slots 1..n: the n returns' positions; the rest: none after (size).
    # Pixels without a return write into slot size + 1, which is never read (it would be read
    # only after a line of returns alone).
    first = count.narrow(dim, 0, 1)  # (a line may be 1 px long)
    slots = torch.cat([count, first, first], dim=dim)  # the table's shape: line length + 2
    slot = _positions(slots, dim)
    table = torch.where(slot == 0, torch.full_like(slot, -1), size + torch.zeros_like(slots))
    table = torch.scatter(table, dim, torch.where(valid, count, size + 1), index.expand_as(count))
    before = torch.gather(table, dim, count)
    after = torch.gather(table, dim, count + (~valid).to(torch.int64))
    return before, after, size


class LineNeighbours(NamedTuple):
    """The measurements on either side of every pixel along one image axis (see :func:`line_neighbours`)."""

    valid: torch.Tensor  #: the pixel itself is a measurement
    inside: torch.Tensor  #: a measurement lies on both sides (or the pixel is one)
    low: torch.Tensor  #: depth of the last measurement at or before the pixel
    high: torch.Tensor  #: depth of the first measurement at or after it
    weight: torch.Tensor  #: the pixel's position between them, 0 (at ``low``) .. 1 (at ``high``)
    span: torch.Tensor  #: pixels from ``low`` to ``high`` (1 at a measurement)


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


def _on_line(lines: LineNeighbours, value: torch.Tensor) -> torch.Tensor:
    """``value`` at and between measurements, 0 outside them.

    At a measurement both neighbours are the pixel itself, so the linear and the nearer-return
    values there are its depth, exactly: one pass over ``inside`` does what a second ``where``
    on the measurements did.
    """
    return torch.where(lines.inside, value, 0.0)


def _linear(lines: LineNeighbours, depth: torch.Tensor) -> torch.Tensor:
    """The linear blend of the two measurements around each pixel (see :func:`line_interpolation`)."""
    return _on_line(lines, lines.low + (lines.high - lines.low) * lines.weight)


def line_interpolation(depth: torch.Tensor, dim: int) -> torch.Tensor:
    """Linear interpolation along ``dim`` between the measurements of each line; 0 outside them.

    A pixel between two returns of its row (``dim=-1``) or column (``dim=-2``) gets the
    linear blend of the two; pixels before the first or after the last return stay 0.

    Args:
        depth: ``B x 1 x H x W`` metres, 0 = none.
    """
    return _linear(line_neighbours(depth, dim), depth)


def rowcol_fill(depth: torch.Tensor, rows: LineNeighbours | None = None) -> torch.Tensor:
    """Separable interpolation: along rows between returns, then along columns (0 where neither reaches).

    ``rows``: :func:`line_neighbours` of ``depth`` along the rows, if the caller has it already.
    """
    rows = line_neighbours(depth, -1) if rows is None else rows
    return line_interpolation(_linear(rows, depth), -2)


#: spans (pixels between the two measurements around a pixel) are fed as log1p(span) / log1p(this)
SPAN_SCALE_PX = 255.0


def line_channels(sparse: torch.Tensor, fallback: torch.Tensor,
                  rows: LineNeighbours | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per axis (row, then column): the linear and the nearer-return fill, and the span between the returns.

    A scan's returns lie on laser rings that run along image rows: where a pixel sits between
    two returns of its own ring a few pixels apart, the row fill is nearly exact, and where the
    two are far apart or disagree it is not. These channels let a DG tell the two apart.

    Returns:
        ``(depths B x 4 x H x W metres: row, row_nearest, column, column_nearest, each
        ``fallback`` where its line does not reach; spans B x 2 x H x W: log1p(span) /
        log1p(SPAN_SCALE_PX) between returns, 0 at a return and where the line does not reach)``.
        ``rows``: :func:`line_neighbours` of ``sparse`` along the rows, if the caller has it already.
    """
    depths, spans = [], []
    for dim in (-1, -2):
        lines = rows if dim == -1 and rows is not None else line_neighbours(sparse, dim)
        for value in (_linear(lines, sparse), _nearest(lines, sparse)):
            depths.append(torch.where(value > 0, value, fallback))
        spans.append(_span(lines))
    return torch.cat(depths, dim=1), torch.cat(spans, dim=1)


def _nearest(lines: LineNeighbours, depth: torch.Tensor) -> torch.Tensor:
    """The nearer (in the image) of the two measurements around each pixel; 0 outside them."""
    return _on_line(lines, torch.where(lines.weight <= 0.5, lines.low, lines.high))


def _span(lines: LineNeighbours, scale_px: float = SPAN_SCALE_PX) -> torch.Tensor:
    """``log1p(span) / log1p(scale_px)`` between two measurements, 0 at one and outside them."""
    span = torch.log1p(lines.span) / math.log1p(scale_px)
    return torch.where(lines.inside & ~lines.valid, span, 0.0)


#: :func:`row_bracket`'s defaults: the widest gap (pixels between the two returns) and the largest
#: relative disagreement of the two returns across which a row's linear fill replaces DG's answer
BRACKET_SPAN_PX = 32
BRACKET_DISAGREEMENT = 0.1


def row_bracket(sparse: torch.Tensor, dense: torch.Tensor, max_span_px: int = BRACKET_SPAN_PX,
                max_disagreement: float = BRACKET_DISAGREEMENT) -> torch.Tensor:
    """``dense`` with the row's linear fill wherever a pixel lies close between two returns that agree.

    A pixel without a return whose row has a return on either side at most ``max_span_px``
    pixels apart, the two within ``max_disagreement`` of each other (``|a - b| / min(a, b)``),
    is almost surely on the surface the two lie on: there the linear blend of the two is nearer
    the truth than a network's answer (measured in docs/evaluation.md). Every other pixel, and
    every return, keeps ``dense``'s value.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none (the input of the completion).
        dense: the completion of ``sparse``, same shape.
    """
    close, value = _bracket(sparse, max_span_px, max_disagreement)
    return torch.where(close, value, dense)


def _bracket(sparse: torch.Tensor, max_span_px: int, max_disagreement: float) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`row_bracket`'s pixels (a bool map) and their row fill."""
    rows = line_neighbours(sparse, -1)
    near = torch.minimum(rows.low, rows.high).clamp(min=1e-6)
    agree = (rows.high - rows.low).abs() <= max_disagreement * near
    close = rows.inside & ~rows.valid & (rows.span <= max_span_px) & agree
    return close, rows.low + (rows.high - rows.low) * rows.weight


#: :func:`row_reach`'s defaults: how far along its row a pixel looks for returns, and how closely they
#: must agree. 4 px: the longest reach whose cost between the rings of thinned synthetic scans stays
#: within 2 % RMSE; longer reaches gain more on realval's 5 fitted frames (docs/evaluation.md)
REACH_PX = 4
REACH_DISAGREEMENT = 0.1


def row_reach(sparse: torch.Tensor, dense: torch.Tensor, reach_px: int = REACH_PX,
              max_disagreement: float = REACH_DISAGREEMENT) -> torch.Tensor:
    """``dense`` with the returns of the row nearby wherever they all agree: one side is enough.

    A pixel without a return whose row holds at least one return within ``reach_px`` pixels
    (left or right), all of those within ``max_disagreement`` of each other
    (``(max - min) / min``), takes their mean weighted by 1 / distance**2 in pixels: on a thinned
    laser ring the nearest returns of the ring are the best guess of what lies between them,
    better than a network's smooth answer, also at the end of a run of returns where
    :func:`row_bracket` has no second return. Every other pixel, and every return, keeps ``dense``.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none (the input of the completion).
        dense: the completion of ``sparse``, same shape.
    """
    width = sparse.shape[-1]
    padded = F.pad(sparse, [reach_px, reach_px])
    total = torch.zeros_like(sparse)
    weights = torch.zeros_like(sparse)
    low = torch.full_like(sparse, float("inf"))
    high = torch.zeros_like(sparse)
    for offset in range(1, reach_px + 1):
        for start in (reach_px - offset, reach_px + offset):  # the return ``offset`` px left, then right
            value = padded[..., start:start + width]
            seen = value > 0
            weight = seen.to(sparse.dtype) / float(offset * offset)
            total = total + value * weight
            weights = weights + weight
            low = torch.where(seen, torch.minimum(low, value), low)
            high = torch.maximum(high, value)
    agree = (weights > 0) & (high - low <= max_disagreement * low)
    return torch.where(agree & (sparse <= 0), total / weights.clamp(min=1e-12), dense)


#: :func:`column_bracket`'s defaults: how many rows up and down a pixel looks for the next scan line,
#: how many columns wide that look is, and how closely returns must agree for the column's line fill.
#: Measured on realval's rings and four simulated sensors (docs/evaluation.md, "Between the rings: column
#: brackets"): 16 rows reach across the gaps of every fourth HDL-64E ring where 12 do not (realval 16-beam
#: MAE 1034 against 1080 mm), 24 cost that protocol's RMSE; 3 columns: a ring's returns leave gaps of a pixel
#: or two; 20 %: of 10-30 %, most of the simulated sensors' MAE gain at the least RMSE cost on real rings
COLUMN_BRACKET_ROWS = 16
COLUMN_BRACKET_COLUMNS = 3
COLUMN_BRACKET_AGREEMENT = 0.2
#: the reach on whole rings that :func:`looks_like_scan` does not take (a VLP-16's or VLP-32C's, 20-30 rows
#: apart in KITTI's crop): chosen on the simulated training trees S_vlp-16 / S_vlp-32c (16 / 24 / 32 / 48
#: rows: MAE 767 / 700 / 667 / 665 and 772 / 758 / 750 / 748 mm), not on the sweep's test trees
COARSE_RING_ROWS = 32


def _next_line(nearest: torch.Tensor, farthest: torch.Tensor, rows: int, below: bool
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per pixel, the nearest row above (``below=False``) or below it, at most ``rows`` rows away,
    with a return in the pixel's row window (``nearest`` / ``farthest``: the nearest and farthest
    return of each pixel's window, 0 and inf where it has none): ``(found, nearest return there,
    farthest return there, rows away)``; 0 where none is found."""
    found = torch.zeros_like(farthest, dtype=torch.bool)
    low, high, away = torch.zeros_like(farthest), torch.zeros_like(farthest), torch.zeros_like(farthest)
    for step in range(1, rows + 1):
        # row r looks at row r - step (above) or r + step (below); the sizes follow the input
        if below:
            far = F.pad(farthest, [0, 0, 0, step])[..., step:, :]
            near = F.pad(nearest, [0, 0, 0, step])[..., step:, :]
        else:
            far = F.pad(farthest, [0, 0, step, 0])[..., :-step, :]
            near = F.pad(nearest, [0, 0, step, 0])[..., :-step, :]
        new = ~found & (far > 0)
        low = torch.where(new, near, low)
        high = torch.where(new, far, high)
        away = torch.where(new, torch.full_like(away, float(step)), away)
        found = found | new
    return found, low, high, away


def column_bracket(sparse: torch.Tensor, dense: torch.Tensor, rows: int = COLUMN_BRACKET_ROWS,
                   columns: int = COLUMN_BRACKET_COLUMNS, agreement: float = COLUMN_BRACKET_AGREEMENT,
                   reach: torch.Tensor | None = None) -> torch.Tensor:
    """``dense`` held between the scan lines above and below each pixel: what ``complete`` puts on
    DG's answer to a raw scan.

    A pixel without a return looks up and down its column (``columns`` wide) for the nearest row
    with a return, at most ``rows`` rows away. Where it finds both, its depth is clamped to the
    range of the returns it found (nearest to farthest, both sides together): between two laser
    rings a surface seldom lies nearer or farther than both, and DG's answer there otherwise
    wanders by a few per cent, and on walls by metres (the "ring texture" between scan lines).
    Where the returns of each side agree within ``agreement`` (``(max - min) / min``) and the
    two sides too, the pixel takes the linear blend of the two sides by row distance instead:
    the column's line fill on one surface. Every return, and every pixel without a line on
    both sides, keeps ``dense``'s value.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none (the scan).
        dense: the completion of ``sparse``, same shape.
        reach: per map, ``B x 1 x 1 x 1``, a reach of at most ``rows`` (one graph for a batch of
            scans of different LiDARs); None: ``rows`` for every map.
    """
    pad = columns // 2
    nearest = -F.max_pool2d(-torch.where(sparse > 0, sparse, torch.full_like(sparse, float("inf"))),
                            (1, columns), 1, (0, pad))
    farthest = F.max_pool2d(sparse, (1, columns), 1, (0, pad))
    up, up_low, up_high, up_rows = _next_line(nearest, farthest, rows, below=False)
    down, down_low, down_high, down_rows = _next_line(nearest, farthest, rows, below=True)
    between = up & down & (sparse <= 0)
    if reach is not None:
        between = between & (up_rows <= reach) & (down_rows <= reach)
    low, high = torch.minimum(up_low, down_low), torch.maximum(up_high, down_high)
    held = torch.where(between, torch.minimum(torch.maximum(dense, low), high), dense)
    up_mid, down_mid = (up_low + up_high) / 2, (down_low + down_high) / 2
    tight = (between & (up_high - up_low <= agreement * up_low) & (down_high - down_low <= agreement * down_low)
             & ((up_mid - down_mid).abs() <= agreement * torch.minimum(up_mid, down_mid)))
    blend = (up_mid * down_rows + down_mid * up_rows) / (up_rows + down_rows).clamp(min=1.0)
    return torch.where(tight, blend, held)


#: :func:`looks_like_scan`'s thresholds: a raw scan's rings put most returns next to another in
#: their row (within 2 px: 0.60-0.69 of them on realval's and synthetic HDL-64E scans, 0.33-0.37
#: on random halves of the same scans) and almost none above or below one (the rings are rows
#: apart: at most 0.016; 0.12-0.23 in a random quarter of annotated depth; docs/evaluation.md)
SCAN_ROW_NEIGHBOURS = 0.5
SCAN_COLUMN_NEIGHBOURS = 0.1


def _neighbour_shares(sparse: torch.Tensor, row_px: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per map: the share of returns with another within ``row_px`` px in their row, the share with
    one directly above or below, and the count of returns (each a ``B`` tensor)."""
    valid = (sparse > 0).to(sparse.dtype)
    rows = F.pad(valid, [row_px, row_px])
    width = valid.shape[-1]
    row = torch.zeros_like(valid)
    for offset in range(1, row_px + 1):
        row = torch.maximum(row, torch.maximum(rows[..., row_px - offset:row_px - offset + width],
                                               rows[..., row_px + offset:row_px + offset + width]))
    columns = F.pad(valid, [0, 0, 1, 1])
    height = valid.shape[-2]
    column = torch.maximum(columns[..., 0:height, :], columns[..., 2:height + 2, :])
    count = valid.sum(dim=(1, 2, 3))
    returns = count.clamp(min=1.0)
    return (valid * row).sum(dim=(1, 2, 3)) / returns, (valid * column).sum(dim=(1, 2, 3)) / returns, count


def looks_like_scan(sparse: torch.Tensor, row_neighbours: float = SCAN_ROW_NEIGHBOURS,
                    column_neighbours: float = SCAN_COLUMN_NEIGHBOURS) -> torch.Tensor:
    """Per map of ``B x 1 x H x W`` metres (0 = none), whether its returns lie as a raw scan's rings do.

    A spinning LiDAR's returns come as lines of closely spaced points (each ring) with empty
    rows between them; a random subset of a scan thins the lines, and denser depth (accumulated
    or annotated) fills the rows between them. True where at least ``row_neighbours`` of the
    returns have another within 2 px in their row and fewer than ``column_neighbours`` one
    directly above or below. A map without returns is taken as a scan. Returns a ``B`` bool tensor.
    """
    row_share, column_share, count = _neighbour_shares(sparse)
    return _scan_like(row_share, column_share, count, row_neighbours, column_neighbours)


def _scan_like(row_share: torch.Tensor, column_share: torch.Tensor, count: torch.Tensor, row_neighbours: float,
               column_neighbours: float) -> torch.Tensor:
    """:func:`looks_like_scan` from :func:`_neighbour_shares`' three (at 2 px)."""
    return ((row_share >= row_neighbours) & (column_share < column_neighbours)) | (count == 0)


#: :func:`thinned_rings`' thresholds. On laser rings, a scan's or a random subset of one, returns with a
#: row neighbour within 2 px outnumber those with one directly above or below at least 36 times, or
#: neither kind exists (realval's scans and synthetic HDL-64E, VLP-16 and VLP-32C scans, 5-100 % of
#: them); in a random 5-50 % of their annotated depth 0.9-5.1 times. Within 3 px in its row,
#: 0.75-0.97 of a raw scan's returns have another (its rings are whole), at most 0.66 of a random
#: half or less of one (docs/evaluation.md).
RINGS_ROW_OVER_COLUMN = 8.0
WHOLE_RING_NEIGHBOURS_3PX = 0.7


def thinned_rings(sparse: torch.Tensor, row_over_column: float = RINGS_ROW_OVER_COLUMN,
                  whole_rings: float = WHOLE_RING_NEIGHBOURS_3PX) -> torch.Tensor:
    """Per map, whether its returns are a random subset of a scan: they lie on laser rings (at least
    ``row_over_column`` times as many of them have another within 2 px in their row as directly
    above or below; not annotated or accumulated depth, which fills the rows between the rings)
    whose runs are broken (fewer than ``whole_rings`` of them have another within 3 px in their
    row; not a raw scan). A ``B`` bool tensor; False for a map without returns."""
    _, on_rings, whole = _ring_runs(sparse, row_over_column)
    return on_rings & (whole < whole_rings)


def _ring_runs(sparse: torch.Tensor, row_over_column: float
               ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor, torch.Tensor]:
    """Per map: :func:`_neighbour_shares` at 2 px, whether the returns lie on laser rings (see
    :func:`thinned_rings`; False without returns), and the share with another within 3 px in their row."""
    shares = _neighbour_shares(sparse, 2)
    row_share, column_share, count = shares
    whole, _, _ = _neighbour_shares(sparse, 3)
    return shares, (row_share >= row_over_column * column_share) & (count > 0), whole


def whole_rings(sparse: torch.Tensor, row_over_column: float = RINGS_ROW_OVER_COLUMN,
                whole: float = WHOLE_RING_NEIGHBOURS_3PX, row_neighbours: float = SCAN_ROW_NEIGHBOURS,
                column_neighbours: float = SCAN_COLUMN_NEIGHBOURS) -> torch.Tensor:
    """Per map, whether its returns are a raw scan's whole laser rings: :func:`looks_like_scan`, or
    returns on rings (as :func:`thinned_rings` tells them) whose runs are whole within 3 px, as a
    LiDAR with a coarser step along the ring than the HDL-64E's gives (the simulated VLP-16 and
    VLP-32C: 0.26-0.29 of their returns have another within 2 px in their row, too few for
    :func:`looks_like_scan`). Where :func:`column_bracket` applies. A ``B`` bool tensor."""
    shares, on_rings, whole_share = _ring_runs(sparse, row_over_column)
    row_share, column_share, count = shares
    return (on_rings & (whole_share >= whole)) | _scan_like(row_share, column_share, count, row_neighbours,
                                                            column_neighbours)


#: :func:`fine_rings`' thresholds. In the bottom quarter of a map's rows (the road, where a LiDAR's rings
#: lie farthest apart in the image) the share of returns with another 1-6 rows above within a column:
#: 0.86-0.91 on simulated OS1-128 scans (KITTI's camera, the crop and the full frame), 0.24-0.30 on simulated
#: HDL-64E scans and 0.38-0.43 on realval's real ones (docs/evaluation.md, "The OS1-128")
FINE_RING_ROWS = 6
FINE_RING_SHARE = 0.65


def fine_rings(sparse: torch.Tensor, rows_apart: int = FINE_RING_ROWS, share_above: float = FINE_RING_SHARE
               ) -> torch.Tensor:
    """Per map, whether its returns are :func:`whole_rings` at most ``rows_apart`` rows apart on the road (at
    least ``share_above`` of the returns in its bottom quarter of rows have another that close above, within a
    column): a 128-beam LiDAR's scan (the simulated OS1-128), not a HDL-64E's.
    ``complete`` treats it as a scan (whether or not it :func:`looks_like_scan`: an OS1-128's returns lie
    1-2 px apart along its rings, on the 2 px test's edge) and DG's fine-ring fill choice runs on it
    after the column brackets. A ``B`` bool tensor."""
    return whole_rings(sparse) & close_rings(sparse, rows_apart, share_above)


def close_rings(sparse: torch.Tensor, rows_apart: int = FINE_RING_ROWS, share_above: float = FINE_RING_SHARE
                 ) -> torch.Tensor:
    """Per map, :func:`fine_rings`' test of the rows between rings alone (for maps known to be
    :func:`whole_rings`, whose test it then spares). A ``B`` bool tensor."""
    valid = (sparse > 0).to(sparse.dtype)
    near = F.pad(F.max_pool2d(valid, (1, 3), stride=1, padding=(0, 1)), [0, 0, rows_apart, 0])
    height = valid.shape[-2]
    above = torch.zeros_like(valid)
    for offset in range(1, rows_apart + 1):  # row r sees rows r - 1 ... r - rows_apart
        above = torch.maximum(above, near[..., rows_apart - offset:rows_apart - offset + height, :])
    rows = _positions(valid, -2)
    counted = valid * (rows * 4 >= (rows.amax(dim=-2, keepdim=True) + 1) * 3).to(valid.dtype)  # the bottom quarter
    count = counted.sum(dim=(1, 2, 3))
    share = (counted * above).sum(dim=(1, 2, 3)) / count.clamp(min=1.0)
    return (share >= share_above) & (count > 0)


def coarse_rings(sparse: torch.Tensor) -> torch.Tensor:
    """Per map, whether its returns are :func:`whole_rings` that neither :func:`looks_like_scan` nor are
    :func:`fine_rings`: a whole scan of a LiDAR whose returns lie pixels apart along its rings (the
    simulated VLP-16 and VLP-32C in KITTI's camera), where ``complete`` reaches :data:`COARSE_RING_ROWS`
    and DG's coarse-ring fill choice runs. A ``B`` bool tensor."""
    (row_share, column_share, count), on_rings, whole_share = _ring_runs(sparse, RINGS_ROW_OVER_COLUMN)
    scan = _scan_like(row_share, column_share, count, SCAN_ROW_NEIGHBOURS, SCAN_COLUMN_NEIGHBOURS)
    return on_rings & (whole_share >= WHOLE_RING_NEIGHBOURS_3PX) & ~scan & ~close_rings(sparse)  # not fine_rings


def row_fills(sparse: torch.Tensor, dense: torch.Tensor, max_span_px: int = BRACKET_SPAN_PX,
              max_disagreement: float = BRACKET_DISAGREEMENT, reach_px: int = REACH_PX,
              skip_unused: bool = False) -> torch.Tensor:
    """:func:`row_bracket`, then, on each map whose returns are :func:`thinned_rings`, :func:`row_reach`
    on the pixels no bracket took: the rows' own fills in place of DG's answer where they are surer.

    The reach stays off on annotated or accumulated depth, where a pixel's row neighbours on one
    side are no surer than the rows above and below it, and on a raw scan, whose gaps within a
    ring are dropouts and depth edges, not holes punched into a measured surface (docs/evaluation.md).
    ``skip_unused``: do not compute the reach when no map of the batch takes it (eager calls; a
    traced graph must not depend on the data, so exports leave it False).
    """
    close, value = _bracket(sparse, max_span_px, max_disagreement)
    rings = thinned_rings(sparse).view(-1, 1, 1, 1)
    if not skip_unused or bool(rings.any()):
        dense = torch.where(rings, row_reach(sparse, dense, reach_px), dense)
    return torch.where(close, value, dense)


def nearest_return(sparse: torch.Tensor) -> torch.Tensor:
    """Every pixel the depth of the return nearest to it in the image (Euclidean pixel distance).

    Jump flooding (Rong and Tan, 2006) with one extra pass at step 1: each pixel keeps the
    position of the nearest return it has seen and looks at what its neighbours ``k`` pixels
    away keep, for ``k`` = the largest power of two below the longer side, then half of that,
    down to 1. Nearly exact (on
    a random 1-25 % of a map the same distance as an exact transform for all but a few pixels in a
    million); every size comes from the input. An ONNX export (traced) fixes the jumps at its example
    input's size (up to 256 px for the shipped models): there a pixel more than 511 px from every
    return finds none and keeps ``dense``'s answer in :func:`median_fill`.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none.

    Returns:
        ``B x 1 x H x W`` metres; 0 everywhere in a map without returns.
    """
    height, width = sparse.shape[-2], sparse.shape[-1]
    rows = _positions(sparse, -2).to(torch.float32).expand_as(sparse)
    cols = _positions(sparse, -1).to(torch.float32).expand_as(sparse)
    far = float(4 * (height + width) + 4)
    seed_r = torch.where(sparse > 0, rows, torch.full_like(rows, -far))
    seed_c = torch.where(sparse > 0, cols, torch.full_like(cols, -far))
    steps: list[int] = []
    step = 1
    while step < max(height, width):
        steps.insert(0, step)
        step *= 2
    steps.append(1)
    for step in steps:
        best = (seed_r - rows) ** 2 + (seed_c - cols) ** 2
        padded_r = F.pad(seed_r, [step, step, step, step], value=-far)
        padded_c = F.pad(seed_c, [step, step, step, step], value=-far)
        for dy in (0, step, 2 * step):
            for dx in (0, step, 2 * step):
                cand_r = padded_r[..., dy:dy + height, dx:dx + width]
                cand_c = padded_c[..., dy:dy + height, dx:dx + width]
                dist = (cand_r - rows) ** 2 + (cand_c - cols) ** 2
                better = dist < best
                seed_r = torch.where(better, cand_r, seed_r)
                seed_c = torch.where(better, cand_c, seed_c)
                best = torch.where(better, dist, best)
    found = seed_r >= 0
    index = (seed_r.clamp(min=0).to(torch.int64) * width + seed_c.clamp(min=0).to(torch.int64)).flatten(-2)
    value = torch.gather(sparse.flatten(-2), -1, index).view_as(sparse)
    return torch.where(found, value, torch.zeros_like(value))


def line_blend(sparse: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """The row's and the column's linear fills, each weighted by 1 / the span between its two returns.

    A pixel between two returns of its row and two of its column takes both fills, the line whose
    returns are closer counting more; one line alone gives its fill; neither, ``fallback``. A
    separable stand-in for a triangulated linear fill, in tensors.
    """
    rows, columns = line_neighbours(sparse, -1), line_neighbours(sparse, -2)
    return _blend(rows, columns, _linear(rows, sparse), _linear(columns, sparse), fallback)


def _blend(rows: LineNeighbours, columns: LineNeighbours, row: torch.Tensor, column: torch.Tensor,
           fallback: torch.Tensor) -> torch.Tensor:
    """:func:`line_blend` from the lines' neighbours and linear fills (0 where a line does not reach)."""
    row_weight = torch.where(row > 0, 1.0 / rows.span, 0.0)
    column_weight = torch.where(column > 0, 1.0 / columns.span, 0.0)
    total = row_weight + column_weight
    return torch.where(total > 0, (row * row_weight + column * column_weight) / total.clamp(min=1e-12), fallback)


def median_of_three(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Per element, the middle one of three values."""
    return torch.maximum(torch.minimum(a, b), torch.minimum(torch.maximum(a, b), c))


#: :func:`denser_than_rings`: the least share of returns with one directly above or below. A random 5 % of
#: synthetic annotated depth has 2.6-6.1 % (synC, synE), 25 % of it 13-28 %; a real scan thinned to a VLP's
#: rings (benchmarks/real_lidars.py: every 2nd or 4th ring, every 2nd return) 0-0.3 %, with almost no
#: return within 2 px in its row either (its rings drift across rows), which the ratio alone took for denser depth
DENSER_COLUMN_NEIGHBOURS = 0.01


def denser_than_rings(sparse: torch.Tensor, row_over_column: float = RINGS_ROW_OVER_COLUMN,
                      column_neighbours: float = DENSER_COLUMN_NEIGHBOURS) -> torch.Tensor:
    """Per map, whether its returns fill the rows between laser rings (annotated or accumulated depth,
    any random share of a measured surface): fewer than ``row_over_column`` times as many of them have
    another within 2 px in their row as directly above or below (see :func:`thinned_rings`), and at
    least ``column_neighbours`` of them have one directly above or below. A ``B`` bool tensor; False
    for a map without returns."""
    row_share, column_share, count = _neighbour_shares(sparse, 2)
    return (row_share < row_over_column * column_share) & (column_share >= column_neighbours) & (count > 0)


def median_fill(sparse: torch.Tensor, dense: torch.Tensor) -> torch.Tensor:
    """Per pixel, the middle one of ``dense``, :func:`line_blend` and :func:`nearest_return`.

    On depth denser than a scan each of the three is wrong in its own places: the network smooths
    depth edges, the line fills cut corners, the nearest return is a step. Where the network's and
    the line fill's answers lie on either side of the nearest return, the median is that return;
    elsewhere it is whichever of the two is nearer to it.
    Returns keep ``dense``'s value (``keep_input`` decides them).
    """
    nearest = nearest_return(sparse)
    middle = median_of_three(dense, line_blend(sparse, dense), torch.where(nearest > 0, nearest, dense))
    return torch.where(sparse > 0, dense, middle)


#: :func:`choice_inputs`: the candidates a learned choice weighs per pixel and the channels it sees
CHOICE_CANDIDATES = 7
CHOICE_FEATURES = 12
#: the depth the choice's absolute-depth channel is centred on (``(ln d - ln this) / 4``)
CHOICE_DEPTH_M = 16.0


def _pooled_range(sparse: torch.Tensor, size: int) -> torch.Tensor:
    """``ln(largest / smallest)`` return within a ``size`` x ``size`` window (0 where none), up to 2."""
    pad = size // 2
    largest = F.max_pool2d(sparse, size, 1, pad)
    smallest = -F.max_pool2d(torch.where(sparse > 0, -sparse, torch.full_like(sparse, -1e3)), size, 1, pad)
    spread = torch.log(largest.clamp(min=0.5)) - torch.log(smallest.clamp(min=0.5))
    return torch.where(largest > 0, spread, 0.0).clamp(0.0, 2.0)


def choice_inputs(sparse: torch.Tensor, dense: torch.Tensor, span_scale_px: float = SPAN_SCALE_PX,
                  centre_m: float = CHOICE_DEPTH_M) -> tuple[torch.Tensor, torch.Tensor]:
    """What a learned per-pixel choice (:class:`depthcli.models.FillChoice`) weighs, and what it sees.

    On depth denser than a scan each answer is wrong in its own places (the network smooths
    depth edges, the line fills cut corners, the nearest return is a step); which one is right
    shows in the returns around the pixel: how far apart they lie, how much they disagree.

    Args:
        sparse: ``B x 1 x H x W`` metres, 0 = none. dense: its completion (> 0), same shape.

    Returns:
        ``(candidates B x 7 x H x W metres: dense, :func:`line_blend`, :func:`nearest_return`,
        the row linear and nearer-return fills, the column ones (each ``dense`` where it does not
        reach); features B x 12 x H x W: ln(candidate / dense) of the six others (within +-1),
        the row and column spans of :func:`line_channels`, the share of returns in the 5 x 5
        window, ln(largest / smallest) return in the 5 x 5 and 9 x 9 windows (up to 2), and
        (ln dense - ln ``centre_m``) / 4)``. The two constants are arguments so that TorchScript
        compiles them as such.
    """
    rows, columns = line_neighbours(sparse, -1), line_neighbours(sparse, -2)
    row, column = _linear(rows, sparse), _linear(columns, sparse)
    blend = _blend(rows, columns, row, column, dense)  # line_blend's, from the neighbours found once
    nearest = nearest_return(sparse)
    fills = [blend, torch.where(nearest > 0, nearest, dense)]
    fills += [torch.where(value > 0, value, dense)
              for value in (row, _nearest(rows, sparse), column, _nearest(columns, sparse))]
    log_dense = torch.log(dense.clamp(min=0.5))
    relative = [(torch.log(fill.clamp(min=0.5)) - log_dense).clamp(-1.0, 1.0) for fill in fills]
    share = F.avg_pool2d((sparse > 0).to(sparse.dtype), 5, 1, 2, count_include_pad=True)
    features = relative + [_span(rows, span_scale_px), _span(columns, span_scale_px), share,
                           _pooled_range(sparse, 5), _pooled_range(sparse, 9), (log_dense - math.log(centre_m)) / 4.0]
    return torch.cat([dense] + fills, dim=1), torch.cat(features, dim=1)


def chosen_fill(sparse: torch.Tensor, dense: torch.Tensor, weights: list[torch.Tensor],
                median_share: float = 0.0) -> torch.Tensor:
    """Per pixel, :func:`choice_inputs`' candidates weighted by a small network's softmax answer.

    ``weights``: the network's six tensors (:class:`depthcli.models.FillChoice` holds them): a
    3 x 3 convolution of the 12 features, a 3 x 3 one dilated by 2 (a 9 x 9 view in all), each
    with a LeakyReLU(0.1), and a 1 x 1 one to the 7 candidates' logits, each with its bias.
    ``median_share`` > 0 blends that share of :func:`median_fill` in, from the same candidates (its
    three are the first three). The returns keep ``dense``'s value. Weights as tensors, not a
    module: the fills stay plain functions that TorchScript compiles.
    """
    candidates, features = choice_inputs(sparse, dense)
    x = F.leaky_relu(F.conv2d(features, weights[0], weights[1], padding=1), 0.1)
    x = F.leaky_relu(F.conv2d(x, weights[2], weights[3], padding=2, dilation=2), 0.1)
    chosen = (torch.softmax(F.conv2d(x, weights[4], weights[5]), dim=1) * candidates).sum(dim=1, keepdim=True)
    if median_share > 0.0:
        middle = median_of_three(candidates[:, 0:1], candidates[:, 1:2], candidates[:, 2:3])
        chosen = torch.lerp(chosen, middle, median_share)
    return torch.where(sparse > 0, dense, chosen)


def classical_fills(sparse: torch.Tensor, dense: torch.Tensor, skip_unused: bool = False,
                    choice: list[torch.Tensor] | None = None,
                    ring_choice: list[torch.Tensor] | None = None, choice_median: float = 0.0) -> torch.Tensor:
    """What ``complete --bracket`` puts on DG's answer ``dense``: :func:`row_fills`; on each map whose
    returns are :func:`thinned_rings`, :func:`chosen_fill` of that with DG's ring choice
    (``ring_choice``: its weights) if it has one; on each map whose returns are
    :func:`denser_than_rings`, :func:`chosen_fill` of that with DG's learned fill choice
    (``choice``), blended with :func:`median_fill` by its share ``choice_median``
    (``ModelConfig.dg_choice_median``), or, without a choice, :func:`median_fill`. ``skip_unused``:
    as :func:`row_fills`', for the reach and the choices (~0.4 s a map)."""
    filled = row_fills(sparse, dense, skip_unused=skip_unused)
    if ring_choice is not None:
        rings = thinned_rings(sparse).view(-1, 1, 1, 1)
        if not skip_unused or bool(rings.any()):
            filled = torch.where(rings, chosen_fill(sparse, filled, ring_choice), filled)
    denser = denser_than_rings(sparse).view(-1, 1, 1, 1)
    if not skip_unused or bool(denser.any()):
        denser_fill = median_fill(sparse, filled) if choice is None else chosen_fill(sparse, filled, choice,
                                                                                     choice_median)
        filled = torch.where(denser, denser_fill, filled)
    return filled


def completion_fills(sparse: torch.Tensor, dense: torch.Tensor, choice: list[torch.Tensor] | None = None,
                     ring_choice: list[torch.Tensor] | None = None, scan_rows: int = COLUMN_BRACKET_ROWS,
                     coarse_rows: int = COARSE_RING_ROWS, coarse_choice: list[torch.Tensor] | None = None,
                     choice_median: float = 0.0, fine_choice: list[torch.Tensor] | None = None) -> torch.Tensor:
    """What ``complete`` puts on DG's answer by default, per map of the batch: :func:`classical_fills`
    on each map that neither :func:`looks_like_scan` nor is :func:`fine_rings`, then :func:`column_bracket`
    on each map of :func:`whole_rings`, reaching ``scan_rows`` rows on scans and fine rings, ``coarse_rows``
    on the others (arguments so that TorchScript compiles them as constants), and :func:`chosen_fill`
    with DG's coarse-ring choice on those others (:func:`coarse_rings`; ``coarse_choice``: its weights),
    with its fine-ring choice on fine rings (``fine_choice``), where DG has them; ``choice_median``: as
    :func:`classical_fills`'."""
    rings = whole_rings(sparse).view(-1, 1, 1, 1)
    fine = rings & close_rings(sparse).view(-1, 1, 1, 1)  # fine_rings, whole_rings computed once
    scan = looks_like_scan(sparse).view(-1, 1, 1, 1) | fine
    filled = torch.where(scan, dense, classical_fills(sparse, dense, choice=choice, ring_choice=ring_choice,
                                                      choice_median=choice_median))
    reach = torch.where(scan, torch.full_like(sparse[:, :, :1, :1], float(scan_rows)),
                        torch.full_like(sparse[:, :, :1, :1], float(coarse_rows)))
    held = column_bracket(sparse, filled, rows=max(scan_rows, coarse_rows), reach=reach)
    if coarse_choice is not None:
        held = torch.where(rings & ~scan, chosen_fill(sparse, held, coarse_choice), held)
    if fine_choice is not None:
        held = torch.where(fine, chosen_fill(sparse, held, fine_choice), held)
    return torch.where(rings, held, filled)
