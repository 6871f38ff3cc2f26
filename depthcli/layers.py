"""Layer plumbing of the networks: convolutions over channel blocks, and the memory layout of their inputs.

Pure tensor functions (no parameters, no device choice), used by :mod:`depthcli.models`; the
inference wrapper picks the layout of the weights (channels_last), these follow it.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch.nn import functional as F

#: a layer's input: one ``B x C x H x W`` tensor, or its channel blocks in order (never concatenated)
Parts = torch.Tensor | Sequence[torch.Tensor]


def split_conv(parts: Parts, weight: torch.Tensor, bias: torch.Tensor | None, stride=1, padding=0) -> torch.Tensor:
    """``conv2d(cat(parts, dim=1), weight, bias)`` without building the concatenation.

    A convolution is a sum over its input channels, so each block is convolved with its slice
    of ``weight`` and the results are added: the decoder's skip connections and the heads'
    ``[decoder features, input]`` then cost no copy of their inputs (the concatenation was a
    full read and write of the widest maps, at full resolution). Same result up to fp32
    rounding of the sum's order.

    Splitting costs a copy of each weight slice and one read and write of the output per extra
    block, where the concatenation costs a write of every input channel: it pays where the
    input has more than twice the output's channels per extra block (the heads, the decoder
    levels below the width cap). Where it does not (the capped levels, ``2 C`` in and ``C``
    out, on small maps), the blocks are concatenated: a choice by channel counts only, so a
    traced graph takes the same path at every size.

    Args:
        parts: a tensor, or blocks ``B x C_i x H x W`` whose channel counts add up to ``weight``'s.
        weight: ``C_out x sum(C_i) x k x k``.
    """
    if not isinstance(parts, torch.Tensor) and weight.shape[1] <= 2 * weight.shape[0] * (len(parts) - 1):
        parts = torch.cat(list(parts), dim=1)
    if isinstance(parts, torch.Tensor):
        return F.conv2d(parts, weight, bias, stride, padding)
    out, start = None, 0
    for part in parts:
        stop = start + part.shape[1]
        y = F.conv2d(part, weight[:, start:stop], bias if out is None else None, stride, padding)
        out = y if out is None else out + y
        start = stop
    return out


def layout_of(weight: torch.Tensor) -> torch.memory_format:
    """The memory format a network's weights are in (the inference wrapper puts them in channels_last)."""
    if weight.dim() == 4 and not weight.is_contiguous() and weight.is_contiguous(memory_format=torch.channels_last):
        return torch.channels_last
    return torch.contiguous_format


def stack_channels(maps: Sequence[torch.Tensor], memory_format: torch.memory_format) -> torch.Tensor:
    """``B x C_i x H x W`` maps -> ``B x sum(C_i) x H x W`` in ``memory_format``, written once.

    The trunk's convolutions read their input in the weights' layout; building it there
    saves the conversion copy that each of the first layer's convolutions would make.
    """
    if memory_format == torch.channels_last:
        return torch.cat([m.permute(0, 2, 3, 1) for m in maps], dim=-1).permute(0, 3, 1, 2)
    return torch.cat(list(maps), dim=1)
