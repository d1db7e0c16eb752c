"""Rail-mask proposer: a small full-frame U-Net that segments every rail track in a frame.

Unlike PatchClass, this network *should* see the whole scene: whether a strip of gravel is a track
bed depends on where the rails run, the horizon and the vanishing point. It gets a scene-wide
receptive field from a global-pooling context branch and dilated convolutions at 1/32 scale, and
stays small (about 0.27 M parameters, ~1.1 MB of float32 safetensors).

The label convention is the seed's: rail heads plus the area between the two rails of every
track (spec §1.1), so an obstacle standing on the track is still "rail" in the target.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from core.models.blocks import conv_bn_relu
from core.models.registry import register_model

_DOWNSAMPLING = 32  # five stride-2 stages
TRAINING_ASPECT = 9 / 16  # height / width of the frames the network is trained on (16:9 video)


@dataclass(frozen=True, slots=True)
class RailMaskConfig:
    """Architecture and working resolution of the rail-mask network.

    Attributes:
        working_size: the long side in px of the training frames, and the size the network
            runs at unless told otherwise: any input is resized to it (aspect kept), padded to a
            multiple of 32, and the logits are resized back.
        inference_size: the long side in px at which a whole frame is proposed
            (`core.detect.railmask.rail_probability`); 0 = `working_size`. Training frames are
            windows zoomed 1 to `data.zoom` times into a scene, so a whole frame at
            `working_size` shows its track at the smallest scale the network has seen; a larger
            size puts it mid-range.
        width: channel count of the first stage; later stages use 1.5x, 2x, 3x, 4x of it.
        in_channels: 3 (RGB).
    """

    working_size: int = 320
    inference_size: int = 0
    width: int = 16
    in_channels: int = 3

    def __post_init__(self) -> None:
        if not 64 <= self.working_size <= 2048:
            raise ValueError(f"working_size must be in [64, 2048] px, got {self.working_size}")
        if self.inference_size and not 64 <= self.inference_size <= 2048:
            raise ValueError(f"inference_size must be in [64, 2048] px, got {self.inference_size}")
        if self.width < 4 or self.width % 2:
            raise ValueError(f"width must be an even number >= 4, got {self.width}")


class RailMaskNet(nn.Module):
    """Segment rail-track pixels in a whole frame of any size.

    Shapes:
        x: (B, in_channels, H, W) float, ImageNet-normalised, any H, W >= 1.
        returns: (B, 2, H, W) logits; channel 1 = rail (rail heads and the area between them).
    """

    def __init__(self, config: RailMaskConfig) -> None:
        super().__init__()
        self.config = config
        self.in_channels = config.in_channels
        w = config.width
        c = [w, w * 3 // 2, 2 * w, 3 * w, 4 * w]  # 16, 24, 32, 48, 64 at the default width
        self.down = nn.ModuleList(
            [
                nn.Sequential(
                    conv_bn_relu(cin, cout, stride=2, affine=True),
                    conv_bn_relu(cout, cout, affine=True),
                )
                for cin, cout in zip([config.in_channels, *c[:-1]], c, strict=True)
            ]
        )
        # Dilations 2 and 4 at 1/32 scale already span ~300 px of a 320 px frame; the pooled branch
        # adds the truly global view (is there a horizon? which side is the sky?).
        self.context = nn.Sequential(
            conv_bn_relu(c[4], c[4], affine=True, dilation=2),
            conv_bn_relu(c[4], c[4], affine=True, dilation=4),
        )
        self.pooled = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(c[4], c[4], 1), nn.ReLU())
        self.fuse = nn.Sequential(
            nn.Conv2d(2 * c[4], c[4], 1, bias=False), nn.BatchNorm2d(c[4]), nn.ReLU(inplace=True)
        )
        self.up = nn.ModuleList(
            [conv_bn_relu(c[i + 1] + c[i], c[i], affine=True) for i in reversed(range(len(c) - 1))]
        )
        self.head = nn.Conv2d(c[0], 2, kernel_size=1)

    def working_shape(
        self, height: int, width: int, long_side: int | None = None
    ) -> tuple[int, int]:
        """(h, w) the frame is resized to before padding: long side `long_side` or working_size."""
        scale = (long_side or self.config.working_size) / max(height, width)
        return max(1, round(height * scale)), max(1, round(width * scale))

    @property
    def proposal_size(self) -> int:
        """Long side in px at which whole frames are proposed: inference_size, else working_size."""
        return self.config.inference_size or self.config.working_size

    @property
    def bottom_pad_rows(self) -> int:
        """Rows of replicate padding below every training frame (12 at working size 320).

        Training frames are 16:9 at `working_size`, so every batch pads the same number of rows
        up to a multiple of 32, and the network has never seen a frame without them. Given none
        (a square or 5:4 image, whose working height is already a multiple of 32), the shipped
        proposer's mask frays near the bottom of the frame, where the track is widest.
        Mean IoU at 320 px without and with the rows: 0.855 -> 0.929 on 40 fresh 5:4 world
        frames, 0.906 -> 0.950 on 40 square held-out-style frames (docs/BENCHMARKS.md, "The
        proposer's bottom padding and a larger inference size").
        """
        return -round(self.config.working_size * TRAINING_ASPECT) % _DOWNSAMPLING

    def padding(self, h: int, w: int) -> tuple[int, int]:
        """(rows below, columns right) that pad an (h, w) working image to multiples of 32.

        At least `bottom_pad_rows` rows go below, as in training (a frame whose own padding would
        be smaller gets 32 more).
        """
        pad_h, pad_w = -h % _DOWNSAMPLING, -w % _DOWNSAMPLING
        if pad_h < self.bottom_pad_rows:
            pad_h += _DOWNSAMPLING
        return pad_h, pad_w

    def forward(self, x: torch.Tensor, long_side: int | None = None) -> torch.Tensor:
        """Logits at the input's size, from the network run at long side `long_side` px.

        `long_side` defaults to `working_size`, the training frames' size.
        """
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"expected (B, {self.in_channels}, H, W) input, got {tuple(x.shape)}")
        height, width = x.shape[-2:]
        h, w = self.working_shape(height, width, long_side)
        if (h, w) != (height, width):
            x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        pad_h, pad_w = self.padding(h, w)
        # Replicate padding: zero (= ImageNet mean grey) borders would look like a scene edge.
        x = F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")
        skips = []
        for stage in self.down:
            x = stage(x)
            skips.append(x)
        x = self.context(x)
        pooled = self.pooled(x).expand_as(x)
        x = self.fuse(torch.cat([x, pooled], dim=1))
        for block, skip in zip(self.up, reversed(skips[:-1]), strict=True):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        logits = self.head(x)  # (B, 2, (h + pad_h) / 2, (w + pad_w) / 2)
        logits = F.interpolate(logits, scale_factor=2.0, mode="bilinear", align_corners=False)
        logits = logits[..., :h, :w]
        if (h, w) != (height, width):
            logits = F.interpolate(
                logits, size=(height, width), mode="bilinear", align_corners=False
            )
        return logits


@register_model("railmask_unet")
def railmask_unet(**overrides) -> RailMaskNet:
    return RailMaskNet(replace(RailMaskConfig(), **overrides))
