import pytest
import torch

from core.losses.anchor import l2sp_penalty


def test_penalty_is_half_the_squared_distance_from_the_anchor():
    theta = [torch.tensor([1.0, 2.0]), torch.tensor([[3.0]])]
    anchor = [torch.tensor([0.0, 0.0]), torch.tensor([[1.0]])]
    # ½ (1 + 4 + 4) = 4.5
    assert float(l2sp_penalty(theta, anchor)) == pytest.approx(4.5)
    assert float(l2sp_penalty(anchor, anchor)) == 0.0


def test_gradient_is_the_offset_from_the_anchor():
    generator = torch.Generator().manual_seed(0)
    theta = [torch.randn(3, 4, generator=generator, requires_grad=True) for _ in range(2)]
    anchor = [t.detach() + torch.randn(3, 4, generator=generator) for t in theta]
    l2sp_penalty(theta, anchor).backward()
    for t, a in zip(theta, anchor, strict=True):
        torch.testing.assert_close(t.grad, t.detach() - a)
    # And numerically, in float64 on a small input.
    small = torch.randn(5, dtype=torch.float64, requires_grad=True)
    fixed = torch.zeros(5, dtype=torch.float64)
    assert torch.autograd.gradcheck(
        lambda x: l2sp_penalty([x], [fixed]).to(torch.float64), (small,)
    )


def test_mismatched_tensors_are_refused():
    with pytest.raises(ValueError, match="2 parameters but 1 anchors"):
        l2sp_penalty([torch.zeros(1), torch.zeros(1)], [torch.zeros(1)])
    with pytest.raises(ValueError, match="vs anchor"):
        l2sp_penalty([torch.zeros(2)], [torch.zeros(3)])
