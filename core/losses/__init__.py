"""Loss functions (pure functions of tensors)."""

from core.losses.masked import masked_cross_entropy

__all__ = ["masked_cross_entropy"]
