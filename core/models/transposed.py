"""Transposed convolutions computed as ordinary convolutions, one output channel group per phase.

PyTorch's CPU `conv_transpose2d` takes a slow path here (torch's profiler shows no oneDNN kernel
under it): in a PatchClass forward pass its four transposed convolutions cost more than twice
its five ordinary ones. The same sums can be had from one `conv2d`. A transposed convolution
with stride s sends input pixel i to outputs o = s·i − p + k (k the kernel tap, p the padding),
so the outputs of one phase r = o mod s draw on a fixed set of taps at fixed input offsets.
Stacking each phase's taps as a small ordinary kernel gives a `conv2d` with s²·C_out output
channels, and interleaving those channels (a pixel shuffle) gives the transposed convolution's
output, equal to float rounding. With s = 1 this is the familiar "flip the kernel and swap its
channel axes". The parameters and their names are `nn.ConvTranspose2d`'s, so saved weights load
unchanged.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn


@functools.lru_cache(maxsize=32)
def _phase_layout(kernel: int, stride: int, padding: int) -> tuple[tuple[int, ...], int, int]:
    """Which kernel tap each (phase, offset) slot of the phase kernels takes, along one axis.

    Output o = s·m + r reads input i = m + d with d = (r + p − k) / s for every tap k where that
    is an integer. Offsets run from d_min to d_max over all phases; a slot with no tap reads the
    zero appended after the k taps.

    Returns:
        (index, d_min, span): index[r * span + j] is the tap (or `kernel` for none) of phase r at
        offset d_min + j; span = d_max − d_min + 1 is the phase kernels' side.
    """
    offsets = {
        (r, k): (r + padding - k) // stride
        for r in range(stride)
        for k in range(kernel)
        if (r + padding - k) % stride == 0
    }
    d_min, d_max = min(offsets.values()), max(offsets.values())
    span = d_max - d_min + 1
    index = [kernel] * (stride * span)
    for (r, k), d in offsets.items():
        index[r * span + d - d_min] = k
    return tuple(index), d_min, span


def phases_cover(
    kernel: int, stride: int, padding: int, output_padding: int = 0, extra: int = 0
) -> bool:
    """True when the s·H rows of the phases hold the transposed convolution's H_out (+ extra).

    H_out = (H − 1)·s − 2p + k + output_padding, so this is k + output_padding + extra − 2p ≤ s.
    """
    return kernel + output_padding + extra - 2 * padding <= stride


def phases_align(kernel: int, stride: int, padding: int) -> bool:
    """True when every phase's taps fit one ceil(k / s)-wide kernel at the same offsets.

    Otherwise the shared phase kernel is wider than any phase needs (4x4, stride 2, padding 1:
    3x3 phase kernels holding 2x2 taps each), and the zeros cost more than the native
    transposed convolution saves (measured on the auto-encoder: training steps 20 % slower).
    """
    return _phase_layout(kernel, stride, padding)[2] == -(-kernel // stride)


def phase_weight(weight: torch.Tensor, stride: int, padding: int) -> tuple[torch.Tensor, int]:
    """The `conv2d` kernel that computes a transposed convolution's phases.

    Args:
        weight: (C_in, C_out, k, k), an `nn.ConvTranspose2d` weight (square kernel).
        stride: s.
        padding: p.

    Returns:
        (kernel, d_min): kernel is (s·s·C_out, C_in, span, span), phase-major (channel
        (r_y·s + r_x)·C_out + c); the input must be padded by −d_min before it (cropped when
        d_min > 0). Differentiable in `weight`: every slot is one tap or zero, gathered.
    """
    c_in, c_out, k, _ = weight.shape
    index, d_min, span = _phase_layout(k, stride, padding)
    taps = torch.cat([weight.reshape(c_in, c_out, k * k), weight.new_zeros(c_in, c_out, 1)], 2)
    rows = torch.tensor(index, device=weight.device)
    none = rows == k
    # Flat tap index of slot (y, x): k_y·k + k_x, or k·k (the zero) when either axis has none.
    flat = torch.where(none[:, None] | none[None, :], k * k, rows[:, None] * k + rows[None, :])
    gathered = taps[:, :, flat.reshape(-1)].reshape(c_in, c_out, stride, span, stride, span)
    # (C_in, C_out, r_y, j_y, r_x, j_x) -> (r_y, r_x, C_out, C_in, j_y, j_x)
    kernel = gathered.permute(2, 4, 1, 0, 3, 5).reshape(stride * stride * c_out, c_in, span, span)
    return kernel, d_min


def conv_transpose2d_by_phases(
    x: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    stride: int,
    padding: int,
    output_padding: int = 0,
    *,
    extra: int = 0,
) -> torch.Tensor:
    """`F.conv_transpose2d(x, weight, bias, stride, padding, output_padding)` through `conv2d`.

    Args:
        x: (B, C_in, H, W).
        weight: (C_in, C_out, k, k).
        bias: (C_out,) or None.
        stride: s, the same on both axes (as `F.conv_transpose2d`'s, and so are the next two).
        padding: p.
        output_padding: rows and columns added at the bottom and right.
        extra: rows and columns to keep past the transposed convolution's bottom and right edge
            (what the phase convolution computes there, for a caller that overwrites them).

    Returns:
        (B, C_out, H_out + extra, W_out + extra), H_out = (H − 1)·s − 2p + k + output_padding;
        channels-last in memory when s > 1 (oneDNN's fast layout for what follows).

    Raises:
        ValueError: the output would need more than s·H rows (k + output_padding + extra − 2p > s).
    """
    k = weight.shape[-1]
    height, width = x.shape[-2:]
    out_h = (height - 1) * stride - 2 * padding + k + output_padding
    out_w = (width - 1) * stride - 2 * padding + k + output_padding
    if not phases_cover(k, stride, padding, output_padding, extra):
        raise ValueError(
            f"a {k}x{k} stride-{stride} padding-{padding} transposed convolution (+{extra}) "
            "reaches past the phases' rows; use F.conv_transpose2d"
        )
    kernel, d_min = phase_weight(weight, stride, padding)
    span = kernel.shape[-1]
    before, after = -d_min, d_min + span - 1
    full_bias = None if bias is None else bias.repeat(stride * stride)
    if before == after >= 0:  # conv2d pads without a padded copy of x (always so for stride 1)
        y = F.conv2d(x, kernel, full_bias, padding=before)
    else:  # F.pad crops where negative
        y = F.conv2d(F.pad(x, (before, after, before, after)), kernel, full_bias)
    if stride > 1:
        b, _, h, w = y.shape
        c = weight.shape[1]
        # (B, s²C, H, W) -> (B, H, r_y, W, r_x, C) -> (B, sH, sW, C), viewed back as NCHW.
        y = y.permute(0, 2, 3, 1).reshape(b, h, w, stride, stride, c)
        y = y.permute(0, 1, 3, 2, 4, 5).reshape(b, stride * h, stride * w, c).permute(0, 3, 1, 2)
    return y[..., : out_h + extra, : out_w + extra]


class PhaseConvTranspose2d(nn.ConvTranspose2d):
    """`nn.ConvTranspose2d` (same parameters and state-dict names) computed by `conv2d` phases.

    Square kernels, equal strides and paddings, no dilation or groups, zero padding, and phases
    that align (`phases_align`); anything else, and a call with ``output_size``, runs
    `nn.ConvTranspose2d`'s own forward.
    """

    def uses_phases(self) -> bool:
        """True when `forward` runs by phases (see the class docstring)."""
        (k, k_x), (s, s_x), (p, p_x), (q, q_x) = (
            self.kernel_size,
            self.stride,
            self.padding,
            self.output_padding,
        )
        return (
            k == k_x
            and s == s_x
            and p == p_x
            and q == q_x
            and self.dilation == (1, 1)
            and self.groups == 1
            and self.padding_mode == "zeros"
            and phases_cover(k, s, p, q)
            and phases_align(k, s, p)
        )

    def by_phases(self, x: torch.Tensor, extra: int = 0) -> torch.Tensor:
        """This layer through `conv_transpose2d_by_phases` (`extra` as there)."""
        return conv_transpose2d_by_phases(
            x,
            self.weight,
            self.bias,
            self.stride[0],
            self.padding[0],
            self.output_padding[0],
            extra=extra,
        )

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if output_size is not None or not self.uses_phases():
            return super().forward(x, output_size)
        return self.by_phases(x)
