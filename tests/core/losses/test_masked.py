import math

import pytest
import torch
import torch.nn.functional as F

from core.losses.masked import masked_cross_entropy


def test_hand_computed_value():
    logits = torch.zeros(1, 2, 1, 2)
    logits[0, 1, 0, 0] = math.log(3.0)  # p(class 1) = 3/4 at pixel 0
    target = torch.tensor([[[1, 0]]])
    mask = torch.tensor([[[True, False]]])
    assert masked_cross_entropy(logits, target, mask).item() == pytest.approx(-math.log(0.75))
    # Unmasked: mean of -log(3/4) and -log(1/2) (pixel 1 has equal logits).
    expected = (-math.log(0.75) - math.log(0.5)) / 2
    assert masked_cross_entropy(logits, target).item() == pytest.approx(expected)


def test_equals_cross_entropy_with_ignore_index():
    torch.manual_seed(0)
    logits = torch.randn(3, 2, 8, 8)
    target = torch.randint(0, 2, (3, 8, 8))
    mask = torch.rand(3, 8, 8) > 0.6
    reference = F.cross_entropy(logits, torch.where(mask, target, 255), ignore_index=255)
    assert masked_cross_entropy(logits, target, mask).item() == pytest.approx(reference.item())


def test_float_weights_give_torchs_class_weighted_mean():
    # Weights that depend only on the class equal torch's own class-weighted cross-entropy.
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 6, 6)
    target = torch.randint(0, 2, (2, 6, 6))
    weights = torch.where(target == 0, 3.0, 1.0)
    reference = F.cross_entropy(logits, target, weight=torch.tensor([3.0, 1.0]))
    assert masked_cross_entropy(logits, target, weights).item() == pytest.approx(reference.item())


def test_empty_mask_gives_zero_with_a_gradient():
    logits = torch.randn(1, 2, 4, 4, requires_grad=True)
    loss = masked_cross_entropy(
        logits, torch.zeros(1, 4, 4, dtype=torch.long), torch.zeros(1, 4, 4)
    )
    loss.backward()
    assert loss.item() == 0.0 and logits.grad is not None


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError):
        masked_cross_entropy(torch.randn(1, 2, 4, 4), torch.zeros(1, 4, 5, dtype=torch.long))
    with pytest.raises(ValueError):
        masked_cross_entropy(torch.randn(1, 2, 4, 4), torch.zeros(1, 4, 4), torch.ones(1, 4, 5))
