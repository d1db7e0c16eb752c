"""Measure a network's receptive field K_p by autograd, rather than trusting arithmetic.

The gradient of one output pixel with respect to the input is non-zero exactly on the input
pixels that pixel depends on. With stride-2 stages that support depends on the output pixel's
position modulo 2 (or 4 with two stride-2 stages), so we probe every phase and report both the
largest side (the paper's K_p) and the smallest.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True, slots=True)
class ReceptiveField:
    """Receptive-field sides in px over all output-pixel phases.

    Attributes:
        largest: max side of the support's bounding box (the paper's K_p).
        smallest: min side over phases.
    """

    largest: int
    smallest: int


def measure_receptive_field_range(
    model: nn.Module, size: int = 128, phases: int = 4, seed: int = 0
) -> ReceptiveField:
    """Probe the output pixels near the centre at every (row, column) phase modulo `phases`.

    The model is run in eval mode (in train mode BatchNorm's batch statistics tie every pixel to
    every other). Two random inputs per phase guard against a ReLU that happens to be off at the
    border of the support.

    Args:
        model: maps (B, C, size, size) to (B, K, size, size); C from ``model.in_channels``.
        size: input side in px; must exceed the receptive field plus `phases`.
        phases: output positions probed per axis (4 covers two stride-2 stages).
        seed: seed for the random probe inputs.

    Returns:
        The largest and smallest side of the support's bounding box, in px.
    """
    was_training = model.training
    model.eval()
    in_channels = int(getattr(model, "in_channels", 3))
    generator = torch.Generator().manual_seed(seed)
    n = phases * phases
    x = torch.randn(2 * n, in_channels, size, size, generator=generator, requires_grad=True)
    try:
        out = model(x)
        centre = size // 2
        picked = []
        for k in range(2 * n):
            dy, dx = divmod(k % n, phases)
            picked.append(out[k, :, centre + dy, centre + dx].sum())
        (grad,) = torch.autograd.grad(torch.stack(picked).sum(), x)
    finally:
        model.train(was_training)
    support = grad.abs().sum(dim=1) > 0  # (2n, size, size)
    support = support[:n] | support[n:]
    sides = []
    for k in range(n):
        rows = torch.nonzero(support[k].any(dim=1)).flatten()
        cols = torch.nonzero(support[k].any(dim=0)).flatten()
        if rows.numel() == 0:
            raise ValueError("output does not depend on the input at all")
        if rows[0] == 0 or cols[0] == 0 or rows[-1] == size - 1 or cols[-1] == size - 1:
            raise ValueError(f"receptive field reaches the border of a {size} px probe; use more")
        sides.append(max(int(rows[-1] - rows[0]) + 1, int(cols[-1] - cols[0]) + 1))
    return ReceptiveField(largest=max(sides), smallest=min(sides))


def measure_receptive_field(model: nn.Module, size: int = 128) -> int:
    """K_p in px: the largest receptive-field side over output-pixel phases (see above)."""
    return measure_receptive_field_range(model, size=size).largest
