"""L2-SP: the squared distance of a network's weights from the weights it was fine-tuned from.

Li, Grandvalet and Davoine, "Explicit Inductive Bias for Transfer Learning with Convolutional
Networks" (ICML 2018). Fine-tuning a small network on a new line pulls it away from what it knew;
weight decay toward the starting point instead of toward zero keeps it near a solution that still
holds on the old data (`core adapt`: docs/BENCHMARKS.md, fourteenth session).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch


def l2sp_penalty(
    parameters: Iterable[torch.Tensor], anchors: Sequence[torch.Tensor]
) -> torch.Tensor:
    """½ Σ ‖θ − θ₀‖² over matching tensors (the recipe's ``train.anchor`` multiplies it).

    Args:
        parameters: the trainable tensors θ, in the order `anchors` was taken.
        anchors: detached copies θ₀ of the same tensors at the start of fine-tuning.

    Returns:
        Scalar tensor, differentiable in `parameters` (its gradient is θ − θ₀).

    Raises:
        ValueError: a different number of tensors, or a shape that does not match.
    """
    parameters = list(parameters)
    if len(parameters) != len(anchors):
        raise ValueError(f"{len(parameters)} parameters but {len(anchors)} anchors")
    # On the anchors' device and dtype (a CUDA run sums on the GPU).
    total = anchors[0].new_zeros(()) if len(anchors) else torch.zeros(())
    for parameter, anchor in zip(parameters, anchors, strict=True):
        if parameter.shape != anchor.shape:
            raise ValueError(f"parameter {tuple(parameter.shape)} vs anchor {tuple(anchor.shape)}")
        total = total + (parameter - anchor).pow(2).sum()
    return 0.5 * total
