"""PatchClass: a shallow U-Net whose receptive field K_p is set by `stages` (seed spec §3).

Each output pixel sees only a K_p x K_p neighbourhood of the input (13, 21, 29, 35 or 51 px for
stages 0-4), so the network can only judge local texture: "does this look like railway track?".
Inside a rail mask, pixels it calls "not railway" are the anomalies (paper §III-A).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial

import torch
from torch import nn

from core.models.blocks import conv_bn_relu, match_size, up_bn_relu
from core.models.colour_input import ChromaCentredConv2d, chroma_channels_of, log_chroma
from core.models.registry import register_model

# Largest receptive field over output-pixel parities, in px (the paper's K_p). The smallest is
# 2-4 px less (seed spec §3.3); tests measure both by autograd.
RECEPTIVE_FIELD_PX = {0: 13, 1: 21, 2: 29, 3: 35, 4: 51}
# What the first convolution reads: "rgb" (the seed) or "log_chroma" (`core.models.colour_input`:
# colour constancy by construction, blind to white-balance casts).
COLOUR_INPUTS = ("rgb", "log_chroma")


@dataclass(frozen=True, slots=True)
class PatchClassConfig:
    """Architecture of one PatchClass network.

    Attributes:
        stages: 0-4, selects the layer recipe and so K_p = 13/21/29/35/51 px; 1 (21 px) is the
            paper default.
        in_channels: 3 for RGB (PatchClass); 6 for image + reconstruction (PatchDiff).
        colour_input: "rgb" (the seed's) or "log_chroma": log luminance and log chroma, with the
            first convolution's chroma filters summing to zero, so no per-channel gain (white
            balance) reaches the rest of the network. Parameter counts and names are the same.
    """

    stages: int = 1
    in_channels: int = 3
    colour_input: str = "rgb"

    def __post_init__(self) -> None:
        if self.stages not in RECEPTIVE_FIELD_PX:
            raise ValueError(
                f"stages must be one of {sorted(RECEPTIVE_FIELD_PX)}, got {self.stages}"
            )
        if self.in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {self.in_channels}")
        if self.colour_input not in COLOUR_INPUTS:
            raise ValueError(
                f"colour_input must be one of {COLOUR_INPUTS}, got {self.colour_input!r}"
            )
        if self.colour_input == "log_chroma" and self.in_channels % 3:
            raise ValueError(
                "colour_input 'log_chroma' needs RGB images (in_channels 3k), "
                f"got {self.in_channels}"
            )


class PatchClassNet(nn.Module):
    """Classify every pixel as railway (1) or not (0) from its K_p x K_p neighbourhood.

    Layers per `stages` are exactly the seed's (spec §3.2), so parameter counts are 56,418 /
    93,378 / 167,234 / 277,954 / 425,602 for stages 0-4 with 3 input channels.

    Shapes:
        x: (B, in_channels, H, W) float, ImageNet-normalised; H and W even (any size runs; odd
            sizes crop the upsampled path by one pixel).
        returns: (B, 2, H, W) logits; channel 0 = "not railway" (anomalous), channel 1 = railway.
    """

    def __init__(self, config: PatchClassConfig) -> None:
        super().__init__()
        self.config = config
        self.in_channels = config.in_channels
        stages = config.stages
        first_conv = nn.Conv2d
        if config.colour_input == "log_chroma":
            chroma = chroma_channels_of(config.in_channels)
            first_conv = partial(ChromaCentredConv2d, chroma_channels=chroma)
        self.block1 = nn.Sequential(
            conv_bn_relu(config.in_channels, 32, conv=first_conv), conv_bn_relu(32, 32)
        )
        # Block 2 and its transposed twin grow with `stages`; this is all that changes K_p.
        if stages == 0:
            self.block2 = nn.Sequential(conv_bn_relu(32, 32, stride=2))
            self.up2 = nn.Sequential(up_bn_relu(32, 32, stride=2))
        elif stages == 1:
            self.block2 = nn.Sequential(conv_bn_relu(32, 32, stride=2), conv_bn_relu(32, 64))
            self.up2 = nn.Sequential(up_bn_relu(64, 32), up_bn_relu(32, 32, stride=2))
        else:
            self.block2 = nn.Sequential(
                conv_bn_relu(32, 32, stride=2), conv_bn_relu(32, 64), conv_bn_relu(64, 64)
            )
            first = up_bn_relu(128, 64) if stages >= 3 else up_bn_relu(64, 64)
            self.up2 = nn.Sequential(first, up_bn_relu(64, 32), up_bn_relu(32, 32, stride=2))
        if stages == 3:
            self.block3 = nn.Sequential(conv_bn_relu(64, 64, stride=2))
            self.up3 = nn.Sequential(up_bn_relu(64, 64, stride=2))
        elif stages == 4:
            self.block3 = nn.Sequential(conv_bn_relu(64, 64, stride=2), conv_bn_relu(64, 128))
            self.up3 = nn.Sequential(up_bn_relu(128, 64), up_bn_relu(64, 64, stride=2))
        else:
            self.block3 = None
            self.up3 = None
        self.up1 = nn.Sequential(up_bn_relu(64, 32), up_bn_relu(32, 32))
        self.classifier = nn.Conv2d(32, 2, kernel_size=1)

    @property
    def receptive_field(self) -> int:
        """K_p: the side in px of the largest input square one output pixel depends on."""
        return RECEPTIVE_FIELD_PX[self.config.stages]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"expected (B, {self.in_channels}, H, W) input, got {tuple(x.shape)}")
        if self.config.colour_input == "log_chroma":
            x = log_chroma(x)
        b1 = self.block1(x)  # (B, 32, H, W)
        b2 = self.block2(b1)  # (B, 32|64, H/2, W/2)
        if self.block3 is not None:
            t3 = match_size(self.up3(self.block3(b2)), b2)  # (B, 64, H/2, W/2), via H/4
            b2 = torch.cat([t3, b2], dim=1)
        t2 = match_size(self.up2(b2), b1)  # (B, 32, H, W)
        return self.classifier(self.up1(torch.cat([t2, b1], dim=1)))


@register_model("patchclass_k13")
def patchclass_k13(**overrides) -> PatchClassNet:
    return PatchClassNet(replace(PatchClassConfig(stages=0), **overrides))


@register_model("patchclass_k21")
def patchclass_k21(**overrides) -> PatchClassNet:
    return PatchClassNet(replace(PatchClassConfig(stages=1), **overrides))


@register_model("patchclass_k29")
def patchclass_k29(**overrides) -> PatchClassNet:
    return PatchClassNet(replace(PatchClassConfig(stages=2), **overrides))


@register_model("patchclass_k35")
def patchclass_k35(**overrides) -> PatchClassNet:
    return PatchClassNet(replace(PatchClassConfig(stages=3), **overrides))


@register_model("patchclass_k51")
def patchclass_k51(**overrides) -> PatchClassNet:
    return PatchClassNet(replace(PatchClassConfig(stages=4), **overrides))
