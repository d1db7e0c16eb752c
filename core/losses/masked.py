"""Per-pixel cross-entropy restricted to a mask (seed spec §4.2)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def masked_cross_entropy(
    logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean softmax cross-entropy over the pixels where `mask` is true, pooled over the batch.

    Equals ``F.cross_entropy(logits, target_with_255_outside_mask, ignore_index=255)``, the seed's
    formulation, but keeps the mask separate from the labels. With an empty mask the loss is 0
    (and still differentiable) rather than NaN, so a batch without supervised pixels is harmless.

    Shapes:
        logits: (B, C, H, W) float.
        target: (B, H, W) integer class indices in [0, C).
        mask: (B, H, W) bool or {0, 1}; None means every pixel. Float weights >= 0 give the
            weighted mean instead (``sampling.object_weight``).

    Returns:
        Scalar tensor.
    """
    if logits.ndim != 4 or target.shape != (logits.shape[0], *logits.shape[2:]):
        raise ValueError(
            f"logits (B, C, H, W) and target (B, H, W) must agree, got {tuple(logits.shape)} "
            f"and {tuple(target.shape)}"
        )
    per_pixel = F.cross_entropy(logits, target.long(), reduction="none")  # (B, H, W)
    if mask is None:
        return per_pixel.mean()
    if mask.shape != per_pixel.shape:
        raise ValueError(f"mask must be {tuple(per_pixel.shape)}, got {tuple(mask.shape)}")
    weight = mask.to(per_pixel.dtype)
    return (per_pixel * weight).sum() / weight.sum().clamp(min=1.0)
