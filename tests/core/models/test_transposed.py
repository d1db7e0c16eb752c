import itertools

import pytest
import torch
import torch.nn.functional as F

from core.models.transposed import (
    PhaseConvTranspose2d,
    conv_transpose2d_by_phases,
    phase_weight,
    phases_align,
)

torch.set_num_threads(1)

# (kernel, stride, padding, output_padding) where the phases cover the output: k + q - 2p <= s.
SHAPES = [
    (k, s, p, q)
    for k, s, p, q in itertools.product((1, 2, 3, 4, 5), (1, 2, 3), (0, 1, 2), (0, 1))
    if p < k and q < s and k + q - 2 * p <= s
]


@pytest.mark.parametrize(("kernel", "stride", "padding", "output_padding"), SHAPES)
def test_equals_conv_transpose2d(kernel, stride, padding, output_padding):
    generator = torch.Generator().manual_seed(kernel * 100 + stride * 10 + padding)
    for height, width in ((5, 7), (8, 8)):
        x = torch.randn(2, 3, height, width, dtype=torch.float64, generator=generator)
        weight = torch.randn(3, 4, kernel, kernel, dtype=torch.float64, generator=generator)
        bias = torch.randn(4, dtype=torch.float64, generator=generator)
        expected = F.conv_transpose2d(x, weight, bias, stride, padding, output_padding)
        got = conv_transpose2d_by_phases(x, weight, bias, stride, padding, output_padding)
        assert got.shape == expected.shape
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)


def test_stride_one_is_the_flipped_kernel():
    weight = torch.arange(2 * 3 * 9, dtype=torch.float64).reshape(2, 3, 3, 3)
    kernel, d_min = phase_weight(weight, stride=1, padding=1)
    assert d_min == -1
    torch.testing.assert_close(kernel, weight.transpose(0, 1).flip(2, 3))


def test_the_seeds_stride_two_unit_takes_each_tap_once():
    # 3x3, stride 2, padding 1: even outputs read tap 1 at offset 0; odd ones taps 2 and 0 at
    # offsets 0 and 1. So the four 2x2 phase kernels hold the 9 taps once, the rest zeros.
    weight = torch.arange(1.0, 10.0, dtype=torch.float64).reshape(1, 1, 3, 3)
    kernel, d_min = phase_weight(weight, stride=2, padding=1)
    assert d_min == 0 and kernel.shape == (4, 1, 2, 2)
    w = weight[0, 0]
    expected = [
        [[w[1, 1], 0], [0, 0]],  # even row, even column
        [[w[1, 2], w[1, 0]], [0, 0]],  # even row, odd column
        [[w[2, 1], 0], [w[0, 1], 0]],  # odd row, even column
        [[w[2, 2], w[2, 0]], [w[0, 2], w[0, 0]]],  # odd row, odd column
    ]
    torch.testing.assert_close(kernel[:, 0], torch.tensor(expected, dtype=torch.float64))


def test_phases_align_only_where_no_phase_kernel_is_wider_than_its_taps():
    assert phases_align(3, 1, 1) and phases_align(3, 2, 1)  # PatchClass's decoder units
    assert not phases_align(4, 2, 1)  # the auto-encoder's: 3x3 phase kernels, 2x2 taps each
    assert PhaseConvTranspose2d(2, 2, 3, 2, padding=1).uses_phases()
    assert not PhaseConvTranspose2d(2, 2, 4, 2, padding=1).uses_phases()


def test_extra_keeps_what_the_phases_compute_past_the_edge():
    x = torch.randn(1, 2, 4, 4, dtype=torch.float64)
    weight = torch.randn(2, 3, 3, 3, dtype=torch.float64)
    exact = F.conv_transpose2d(x, weight, None, 2, 1)  # 7 x 7
    wider = conv_transpose2d_by_phases(x, weight, None, 2, 1, extra=1)
    assert wider.shape == (1, 3, 8, 8)
    torch.testing.assert_close(wider[..., :7, :7], exact)
    with pytest.raises(ValueError, match="reaches past"):
        conv_transpose2d_by_phases(x, weight, None, 2, 1, extra=2)


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("channels_last", [False, True])
def test_module_matches_conv_transpose2d_forward_and_gradients(stride, channels_last):
    torch.manual_seed(stride)
    native = torch.nn.ConvTranspose2d(4, 5, 3, stride, padding=1)
    phased = PhaseConvTranspose2d(4, 5, 3, stride, padding=1)
    phased.load_state_dict(native.state_dict())  # same parameters, same names
    x = torch.randn(2, 4, 6, 10)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    x_native, x_phased = x.clone().requires_grad_(), x.clone().requires_grad_()
    expected, got = native(x_native), phased(x_phased)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    upstream = torch.randn_like(expected)
    (expected * upstream).sum().backward()
    (got * upstream).sum().backward()
    torch.testing.assert_close(x_phased.grad, x_native.grad, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(phased.weight.grad, native.weight.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(phased.bias.grad, native.bias.grad, rtol=1e-4, atol=1e-4)


def test_module_falls_back_where_phases_do_not_apply():
    torch.manual_seed(0)
    x = torch.randn(1, 2, 5, 5)
    for kwargs in ({"dilation": 2}, {"groups": 2}):
        phased = PhaseConvTranspose2d(2, 2, 3, 2, padding=1, **kwargs)
        assert not phased.uses_phases()
        native = F.conv_transpose2d(
            x,
            phased.weight,
            phased.bias,
            2,
            1,
            dilation=kwargs.get("dilation", 1),
            groups=kwargs.get("groups", 1),
        )
        torch.testing.assert_close(phased(x), native)
    phased = PhaseConvTranspose2d(2, 2, 3, 2, padding=1)
    assert phased(x, output_size=[10, 10]).shape[-2:] == (10, 10)  # output_size: native forward


def test_bfloat16_autocast_stays_close():
    torch.manual_seed(0)
    native = torch.nn.ConvTranspose2d(8, 8, 3, 2, padding=1)
    phased = PhaseConvTranspose2d(8, 8, 3, 2, padding=1)
    phased.load_state_dict(native.state_dict())
    x = torch.randn(2, 8, 16, 16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = phased(x)
    assert got.dtype == torch.bfloat16
    torch.testing.assert_close(got.float(), native(x), rtol=0.05, atol=0.05)
