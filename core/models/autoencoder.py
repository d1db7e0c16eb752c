"""The global method's networks: the auto-encoder and its conditional discriminator (seed §5).

The auto-encoder squeezes a 224 px crop through a 7 x 7 x 16 bottleneck (784 numbers for 150,528
values), so it can only keep what is typical of railway scenes; an obstacle, which it has never
had to reproduce, comes back faded or replaced by track (paper §III-B). A semantic-difference
network (PatchDiff, `core.models.patchclass` with 6 input channels) then compares image and
reconstruction with a small receptive field.

Differences from the seed's ``AeSegParam02`` "8810" (spec §5.1), on purpose:
- the segmentation decoder, the 8 never-trained "segmentation" bottleneck channels and the HSV
  parameter net are gone (``w_seg = 0`` in every paper run left them untrained, spec §5.1 (a)):
  the bottleneck is the 16 channels the decoder reads;
- the discriminator's last 14 x 14 convolution is preceded by an adaptive average pool to 14 x 14,
  the identity at 224 px, so other sizes that are multiples of 32 run too.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn

from core.models.registry import register_model

# Five stride-2 stages: the side must be a multiple of 2**5.
SIDE_MULTIPLE = 32


def _conv(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> list[nn.Module]:
    """Conv (bias) -> BN(affine=False) -> ReLU, padding 1 (3x3 keeps the size, 4x4/s2 halves it)."""
    return [
        nn.Conv2d(in_channels, out_channels, kernel, stride, padding=1),
        nn.BatchNorm2d(out_channels, affine=False),
        nn.ReLU(inplace=True),
    ]


def _up(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> list[nn.Module]:
    """ConvTranspose (bias) -> BN(affine=False) -> ReLU; 4x4/s2/p1 doubles the size exactly."""
    return [
        nn.ConvTranspose2d(in_channels, out_channels, kernel, stride, padding=1),
        nn.BatchNorm2d(out_channels, affine=False),
        nn.ReLU(inplace=True),
    ]


@dataclass(frozen=True, slots=True)
class AutoEncoderConfig:
    """Architecture of the auto-encoder.

    Attributes:
        width: channels of the first stage (seed 32); stages use width x (1, 2, 2, 4, 8).
        code_channels: bottleneck channels at 1/32 of the side (seed: the 16 the decoder reads).
    """

    width: int = 32
    code_channels: int = 16

    def __post_init__(self) -> None:
        if self.width < 4 or self.code_channels < 1:
            raise ValueError(
                f"need width >= 4 and code_channels >= 1, got {self.width}, {self.code_channels}"
            )


class AutoEncoder(nn.Module):
    """Image -> 1/32-side code -> obstacle-free image (seed spec §5.1 without the unused heads).

    Every convolution but the last is followed by BN(affine=False) and ReLU, the bottleneck
    included (so the code is non-negative and batch-normalised, as in the seed).

    Shapes:
        x: (B, 3, H, W) float, ImageNet-normalised RGB; H and W multiples of 32.
        returns: (B, 3, H, W) float in [-1, 1] (tanh), i.e. 2 * RGB_[0,1] - 1.
    """

    def __init__(self, config: AutoEncoderConfig) -> None:
        super().__init__()
        self.config = config
        w, c = config.width, config.code_channels
        stage = (w, w, 2 * w, 2 * w, 4 * w)  # channels inside stages 1-5
        down = (w, 2 * w, 2 * w, 4 * w, 8 * w)  # channels after each stage's stride-2 conv
        layers: list[nn.Module] = []
        previous = 3
        for inner, out in zip(stage, down, strict=True):
            layers += _conv(previous, inner) + _conv(inner, inner) + _conv(inner, out, 4, 2)
            previous = out
        for out in (4 * w, 2 * w, w, w, c):  # block 6: 3x3 convs 256 -> 128 -> 64 -> 32 -> 32 -> C
            layers += _conv(previous, out)
            previous = out
        self.encoder = nn.Sequential(*layers)
        layers = []
        for out in (c, w, 2 * w, 4 * w, 8 * w):  # t6: 3x3 C -> C -> 32 -> 64 -> 128 -> 256
            layers += _up(previous, out)
            previous = out
        layers += _up(previous, 4 * w, 4, 2)  # 1/32 -> 1/16
        for inner, out in ((4 * w, 2 * w), (2 * w, 2 * w), (2 * w, w), (w, w)):  # t5 .. t2
            layers += _up(inner, inner) + _up(inner, inner) + _up(inner, out, 4, 2)
        layers += _up(w, w) + [nn.ConvTranspose2d(w, 3, 3, 1, padding=1), nn.Tanh()]  # t1
        self.decoder = nn.Sequential(*layers)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised -> (B, code_channels, H/32, W/32) code, >= 0."""
        _check_input(x, 3)
        return self.encoder(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encode(x))


def _check_input(x: torch.Tensor, channels: int) -> None:
    if x.ndim != 4 or x.shape[1] != channels:
        raise ValueError(f"expected (B, {channels}, H, W) input, got {tuple(x.shape)}")
    h, w = x.shape[-2:]
    if h % SIDE_MULTIPLE or w % SIDE_MULTIPLE:
        raise ValueError(
            f"the auto-encoder needs sides that are multiples of {SIDE_MULTIPLE} px, got {w}x{h}; "
            "pad the image (core.detect.pipeline pads and crops back)"
        )


@dataclass(frozen=True, slots=True)
class DiscriminatorConfig:
    """Architecture of the conditional discriminator.

    Attributes:
        in_channels: 4 = RGB in [-1, 1] plus the rail mask (conditional, the seed's ``cgan = 1``);
            3 without the mask.
        width: channels of the first layer (seed 64); then x2 per layer up to 8x.
    """

    in_channels: int = 4
    width: int = 64

    def __post_init__(self) -> None:
        if self.in_channels not in (3, 4) or self.width < 4:
            raise ValueError(f"need in_channels 3 or 4 and width >= 4, got {self}")


class Discriminator(nn.Module):
    """A global discriminator: one "real" probability per image, not a PatchGAN (seed §5.2).

    Shapes:
        x: (B, in_channels, H, W): image in [-1, 1] (3 ch) then the rail mask in {0, 1} (1 ch);
            H and W multiples of 16.
        returns: (B, 1) logits (the seed's sigmoid is folded into the BCE-with-logits loss, which is
            the same function, computed stably).
    """

    def __init__(self, config: DiscriminatorConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        previous = config.in_channels
        for factor in (1, 2, 4, 8):
            out = config.width * factor
            layers += [
                nn.Conv2d(previous, out, 4, 2, padding=1),
                nn.BatchNorm2d(out, affine=False),
                nn.LeakyReLU(0.2, inplace=True),
            ]
            previous = out
        self.features = nn.Sequential(*layers)
        # At 224 px the features are 14 x 14 and the pool is the identity (the seed's layout).
        self.pool = nn.AdaptiveAvgPool2d(14)
        self.head = nn.Conv2d(previous, 1, 14)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.config.in_channels:
            raise ValueError(
                f"expected (B, {self.config.in_channels}, H, W) input, got {tuple(x.shape)}"
            )
        return self.head(self.pool(self.features(x))).flatten(1)


@register_model("autoencoder")
def autoencoder(**overrides) -> AutoEncoder:
    return AutoEncoder(replace(AutoEncoderConfig(), **overrides))


@register_model("discriminator")
def discriminator(**overrides) -> Discriminator:
    return Discriminator(replace(DiscriminatorConfig(), **overrides))
