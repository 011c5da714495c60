"""Tests of gadet.models.encoder.BevEncoder."""

import pytest
import torch

from gadet.models.encoder import BevEncoder


@pytest.mark.parametrize("out_stride", [1, 2])
def test_output_shape_covers_odd_grids_and_is_channels_last(out_stride):
    enc = BevEncoder(
        6, widths=(8, 16, 16), convs_per_stage=1, out_channels=32, out_stride=out_stride
    )
    out = enc(torch.rand(2, 6, 51, 37))
    assert out.shape == (2, 32, -(-51 // out_stride), -(-37 // out_stride))
    assert out.is_contiguous(memory_format=torch.channels_last)
    assert torch.isfinite(out).all()


def test_frames_do_not_mix_in_eval_mode():
    torch.manual_seed(0)
    enc = BevEncoder(6, widths=(8, 16), convs_per_stage=1).eval()
    a, b = torch.rand(1, 6, 20, 20), torch.rand(1, 6, 20, 20)
    both = enc(torch.cat([a, b]))
    torch.testing.assert_close(both[1:], enc(b))


def test_gradient_reaches_the_input():
    enc = BevEncoder(6, widths=(8, 16, 16), convs_per_stage=1)
    x = torch.rand(1, 6, 16, 16, requires_grad=True)
    enc(x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_bad_stride_raises():
    with pytest.raises(ValueError, match="out_stride"):
        BevEncoder(6, widths=(8, 16), out_stride=4)
