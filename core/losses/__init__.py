"""Loss functions (pure functions of tensors)."""

from core.losses.anchor import l2sp_penalty
from core.losses.masked import masked_cross_entropy

__all__ = ["l2sp_penalty", "masked_cross_entropy"]
