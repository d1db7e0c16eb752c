"""Convolution units shared by the RailSight networks.

The PatchClass units follow the seed exactly (seed spec §3.1): 3x3 kernels with bias, then
BatchNorm *without* affine parameters, then ReLU. The affine-free BN is why the parameter counts
in §3.4 hold: BN contributes running statistics but no learnable weights.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from core.models.transposed import PhaseConvTranspose2d


def conv_bn_relu(
    in_channels: int,
    out_channels: int,
    stride: int = 1,
    *,
    affine: bool = False,
    dilation: int = 1,
    conv: Callable[..., nn.Conv2d] = nn.Conv2d,
) -> nn.Sequential:
    """3x3 convolution (with bias) -> BatchNorm -> ReLU; the seed's encoder unit "E".

    `conv` builds the convolution from `nn.Conv2d`'s arguments: a subclass such as
    `core.models.colour_input.ChromaCentredConv2d` (with its own arguments bound) changes how
    the filters apply, not the unit's parameters.

    Shapes:
        (B, in_channels, H, W) -> (B, out_channels, ceil(H / stride), ceil(W / stride)).
    """
    return nn.Sequential(
        conv(
            in_channels,
            out_channels,
            kernel_size=3,
            stride=stride,
            padding=dilation,
            dilation=dilation,
            bias=True,
        ),
        nn.BatchNorm2d(out_channels, affine=affine),
        nn.ReLU(inplace=True),
    )


def up_bn_relu(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """3x3 transposed convolution -> (pad) -> BatchNorm(affine=False) -> ReLU; the seed's "D1"/"D2".

    With stride 2 the transposed convolution maps n -> 2n - 1 and a one-pixel zero pad on the right
    and bottom restores 2n, as in the seed; the pad sits before BN so BN sees the same statistics
    the seed's network saw. The transposed convolution is `nn.ConvTranspose2d`'s, computed as an
    ordinary convolution (`core.models.transposed`: the same result, faster on CPU).

    Shapes:
        (B, in_channels, H, W) -> (B, out_channels, stride * H, stride * W).
    """
    if stride not in (1, 2):
        raise ValueError(f"stride must be 1 or 2, got {stride}")
    layers: list[nn.Module] = [
        PhaseConvTranspose2d(in_channels, out_channels, kernel_size=3, stride=stride, padding=1)
    ]
    if stride == 2:
        layers.append(nn.ZeroPad2d((0, 1, 0, 1)))
    layers += [nn.BatchNorm2d(out_channels, affine=False), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def match_size(tensor: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Crop `tensor`'s last two dimensions to `reference`'s (an upsampled path may be 1 px larger).

    For sizes where the seed's network works (even H and W, multiples of 4 from stages 3 on) this
    is a no-op; for other sizes it lets the same weights run instead of failing in `torch.cat`.
    """
    h, w = reference.shape[-2:]
    if tensor.shape[-2] < h or tensor.shape[-1] < w:
        raise ValueError(f"cannot crop {tuple(tensor.shape[-2:])} to {(h, w)}")
    return tensor[..., :h, :w]
