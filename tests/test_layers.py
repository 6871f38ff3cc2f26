"""Layer plumbing: convolutions to few output channels padded on the CPU in inference, same answer."""

from __future__ import annotations

import pytest
import torch
from torch.nn import functional as F
from torch.utils.flop_counter import FlopCounterMode

from depthcli import layers


@pytest.mark.parametrize("out_ch", [1, 4, 5])
@pytest.mark.parametrize("channels_last", [False, True])
def test_a_padded_convolution_answers_as_the_plain_one(out_ch, channels_last):
    g = torch.Generator().manual_seed(out_ch)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    x = torch.randn(2, 16, 24, 40, generator=g).contiguous(memory_format=fmt)
    weight = torch.randn(out_ch, 16, 3, 3, generator=g).contiguous(memory_format=fmt)
    bias = torch.randn(out_ch, generator=g)
    with torch.inference_mode():
        got = layers.conv2d(x, weight, bias, 1, 1)
        want = F.conv2d(x, weight, bias, 1, 1)
    assert got.shape == want.shape == (2, out_ch, 24, 40)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_padding_only_without_autograd_and_unpadded_counts_the_real_flops():
    x = torch.randn(1, 16, 16, 16)
    weight = torch.randn(1, 16, 3, 3, requires_grad=True)
    out = layers.conv2d(x, weight, None, 1, 1)  # training: the plain convolution, gradients as ever
    out.sum().backward()
    assert out.is_contiguous() and weight.grad.shape == weight.shape

    def flops(context) -> int:
        counter = FlopCounterMode(display=False)
        with torch.inference_mode(), context, counter:
            layers.conv2d(x, weight.detach(), None, 1, 1)
        return counter.get_total_flops()

    plain = 2 * 16 * 9 * 16 * 16  # multiply + add per input channel and tap, per output pixel
    assert flops(layers.unpadded()) == plain
    assert flops(torch.inference_mode()) == layers.MIN_OUT_CHANNELS * plain  # what runs is padded
    assert layers.MIN_OUT_CHANNELS == 8  # restored after unpadded()
