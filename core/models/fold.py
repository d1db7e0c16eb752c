"""Inference copies of the networks with each BatchNorm folded into the convolution before it.

In eval mode BatchNorm is a fixed per-channel affine map, y = (x − μ)·γ/√(σ² + ε) + β, so a
convolution followed by it is one convolution with rescaled weights and a shifted bias. Folding
removes a full pass over every activation map (about a fifth of a PatchClass forward pass on
CPU). The trained module is never changed: training, BatchNorm calibration
(`core.calibrate`) and saving keep working on it, and `FoldedCopy` rebuilds the folded copy
whenever its parameters or running statistics change.

Folded, within each `nn.Sequential`: ``Conv2d → BatchNorm2d``, ``ConvTranspose2d → BatchNorm2d``
and the seed's stride-2 decoder unit ``ConvTranspose2d → ZeroPad2d((0, e, 0, e)) → BatchNorm2d``
(`core.models.blocks.up_bn_relu`), whose padded border becomes the constant BN(0). Anything
else (a BatchNorm that uses batch statistics, a convolution subclass with its own forward such
as `ChromaCentredConv2d`) is left as it is.
"""

from __future__ import annotations

import copy
from itertools import chain
from typing import Any

import torch
from torch import nn

from core.models.transposed import PhaseConvTranspose2d, phases_cover


def batchnorm_affine(norm: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """(scale, shift), each (C,) float64: eval-mode ``norm(x) = x·scale + shift`` per channel."""
    scale = torch.rsqrt(norm.running_var.double() + norm.eps)
    if norm.weight is not None:
        scale = scale * norm.weight.detach().double()
    shift = -norm.running_mean.double() * scale
    if norm.bias is not None:
        shift = shift + norm.bias.detach().double()
    return scale, shift


def _foldable(norm: nn.Module, channels: int) -> bool:
    return (
        isinstance(norm, nn.BatchNorm2d)
        and norm.track_running_stats
        and norm.running_mean is not None
        and norm.num_features == channels
    )


def _scaled(layer: nn.Module, norm: nn.BatchNorm2d, out_axis: int) -> list[nn.Parameter]:
    """[weight, bias] of `layer` followed by `norm`; `out_axis` is the weight's C_out axis."""
    scale, shift = batchnorm_affine(norm)
    dtype = layer.weight.dtype
    shape = [1] * layer.weight.ndim
    shape[out_axis] = -1
    weight = layer.weight.detach().double() * scale.view(shape)
    bias = layer.bias.detach().double() if layer.bias is not None else torch.zeros_like(scale)
    return [nn.Parameter(weight.to(dtype)), nn.Parameter((bias * scale + shift).to(dtype))]


def _fold_conv(conv: nn.Conv2d, norm: nn.BatchNorm2d) -> nn.Conv2d:
    folded = copy.deepcopy(conv)
    folded.weight, folded.bias = _scaled(conv, norm, out_axis=0)
    return folded


def _fold_transposed(up: nn.ConvTranspose2d, norm: nn.BatchNorm2d) -> PhaseConvTranspose2d:
    folded = PhaseConvTranspose2d(
        up.in_channels,
        up.out_channels,
        up.kernel_size,
        up.stride,
        up.padding,
        up.output_padding,
        up.groups,
        bias=True,
        dilation=up.dilation,
        padding_mode=up.padding_mode,
        device=up.weight.device,
        dtype=up.weight.dtype,
    )
    folded.weight, folded.bias = _scaled(up, norm, out_axis=1)
    return folded


class PaddedPhaseUp(nn.Module):
    """The folded ``ConvTranspose2d → ZeroPad2d((0, e, 0, e)) → BatchNorm2d`` unit.

    The transposed convolution's phases already cover the e padded rows and columns; they are
    overwritten with what BatchNorm made of the zero pad (its shift), so no padded copy is made.

    Shapes:
        (B, C_in, H, W) -> (B, C_out, H_out + e, W_out + e).
    """

    def __init__(self, up: PhaseConvTranspose2d, border: torch.Tensor, extra: int) -> None:
        super().__init__()
        self.up = up
        self.extra = extra
        self.register_buffer("border", border.to(up.weight.dtype).view(1, -1, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.up.by_phases(x, extra=self.extra)
        y[..., -self.extra :, :] = self.border
        y[..., :, -self.extra :] = self.border
        return y


def _padded_up(up: nn.ConvTranspose2d, pad: nn.ZeroPad2d, norm: nn.Module) -> nn.Module | None:
    """The folded stride-2 decoder unit, or None where its shape is not the seed's."""
    if not _foldable(norm, up.out_channels):
        return None
    left, right, top, bottom = pad.padding
    if left or top or right != bottom or right < 1:
        return None
    folded = _fold_transposed(up, norm)
    k, s, p, q = (
        folded.kernel_size[0],
        folded.stride[0],
        folded.padding[0],
        folded.output_padding[0],
    )
    if not folded.uses_phases() or not phases_cover(k, s, p, q, extra=right):
        return None  # runs natively, or its phases stop short of the padded border
    return PaddedPhaseUp(folded, batchnorm_affine(norm)[1], right)


def _fold_sequential(sequence: nn.Sequential) -> nn.Sequential:
    layers = list(sequence)
    out: list[nn.Module] = []
    i = 0
    while i < len(layers):
        layer = layers[i]
        after = layers[i + 1 : i + 3]
        if type(layer) is nn.Conv2d and after and _foldable(after[0], layer.out_channels):
            out.append(_fold_conv(layer, after[0]))
            i += 2
            continue
        if isinstance(layer, nn.ConvTranspose2d) and after:
            if _foldable(after[0], layer.out_channels):
                out.append(_fold_transposed(layer, after[0]))
                i += 2
                continue
            if len(after) == 2 and isinstance(after[0], nn.ZeroPad2d):
                unit = _padded_up(layer, after[0], after[1])
                if unit is not None:
                    out.append(unit)
                    i += 3
                    continue
        out.append(_fold_children(layer))
        i += 1
    return nn.Sequential(*out)


def _fold_children(module: nn.Module) -> nn.Module:
    if isinstance(module, nn.Sequential):
        return _fold_sequential(module)
    for name, child in list(module.named_children()):
        setattr(module, name, _fold_children(child))
    return module


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """An eval-mode copy of `model` with its BatchNorm layers folded (see the module docstring).

    Args:
        model: any module; it is not changed (its mode included).

    Returns:
        A deep copy in eval mode whose forward equals ``model.eval()``'s to float rounding
        (about 1e-6 relative in float32), with the same attributes (``config`` and the like).
    """
    return _fold_children(copy.deepcopy(model)).eval()


class FoldedCopy:
    """`fold_batchnorm(model)` kept between calls until the model's tensors change.

    The key is every parameter's and buffer's storage and version counter, which in-place
    updates (an optimiser step, ``load_state_dict``, BatchNorm calibration) advance. Tensors made
    under `torch.inference_mode` keep no version counter: such a model is folded afresh each call.
    Copies of the last `keep` models are kept (a detector folds its network and its
    auto-encoder); each entry is replaced in one assignment, so threads sharing a detector see a
    whole entry or none.
    """

    def __init__(self, keep: int = 4) -> None:
        self.keep = keep
        self._entries: dict[int, tuple[nn.Module, tuple, nn.Module]] = {}

    def of(self, model: Any) -> Any:
        """The folded copy of `model` (eval mode), rebuilt when `model` or its tensors changed.

        Anything that is not an `nn.Module` (a plain callable standing in for a network) is
        returned as it is.
        """
        if not isinstance(model, nn.Module):
            return model
        tensors = list(chain(model.parameters(), model.buffers()))
        if any(t.is_inference() for t in tensors):
            return fold_batchnorm(model)
        key = tuple((t.data_ptr(), t._version) for t in tensors)
        entry = self._entries.get(id(model))
        if entry is not None and entry[0] is model and entry[1] == key:
            return entry[2]
        folded = fold_batchnorm(model)
        if id(model) not in self._entries and len(self._entries) >= self.keep:
            self._entries.pop(next(iter(self._entries)), None)  # the oldest
        self._entries[id(model)] = (model, key, folded)
        return folded
