"""Colour constancy by construction: an input a network cannot read a white-balance cast from.

A camera's white balance multiplies R, G and B by gains (g_R, g_G, g_B), in linear light and,
since a power-law tone curve keeps products products, in sRGB too. In log space a gain is a
constant offset: log(g_c I_c) = log g_c + log I_c. So the two log-chroma channels

    u = log R - log G,    v = log B - log G

shift by constants under any cast, and a convolution whose filters sum to zero over their window on
u and v (`ChromaCentredConv2d`) does not see the shift at all. The third channel, log luminance
log((R + G + B) / 3), keeps the filters unconstrained, so brightness and its absolute level stay
visible (exposure is left to augmentation). Everything after the first convolution is exactly
invariant to casts, up to the small `LOG_EPS` floor and to clipping at 255.

What it cannot see: the absolute colour of a region (a uniformly red coat reads as "some chroma
step at its edges", not as red), hue rotations and greyscale (not gains), and exposure.
"""

from __future__ import annotations

import torch
from torch import nn

from core.models.preprocess import IMAGENET_MEAN, IMAGENET_STD

# Floor added to RGB in [0, 1] before the log (about 2.5 grey levels): keeps dark, noisy pixels
# from dominating u and v. Under a gain g it leaves an invariance error of about
# LOG_EPS (1 - g) / (g I) in log units: 0.01 at I = 0.25 and g = 0.8.
LOG_EPS = 0.01
# Channel order of `log_chroma`: 0 = log luminance (free filters), 1 = u, 2 = v (zero-sum filters).
CHROMA_CHANNELS = (1, 2)


def log_chroma(x: torch.Tensor) -> torch.Tensor:
    """ImageNet-normalised RGB -> (log luminance, log R/G, log B/G), per pixel.

    Shapes:
        x: (B, 3k, H, W) float, ImageNet-normalised (`core.models.preprocess`); k RGB images
            stacked on the channel axis (PatchDiff: k = 2), each mapped alike.
        returns: (B, 3k, H, W) float; per image (log((R + G + B) / 3 + eps), u, v), where a grey
            pixel has u = v = 0 and log luminance lies in [log eps, log(1 + eps)] ≈ [-4.6, 0.01].
    """
    if x.ndim != 4 or x.shape[1] % 3:
        raise ValueError(f"expected (B, 3k, H, W) RGB input, got {tuple(x.shape)}")
    b, c, h, w = x.shape
    k = c // 3
    mean = x.new_tensor(IMAGENET_MEAN * k).view(1, c, 1, 1)
    std = x.new_tensor(IMAGENET_STD * k).view(1, c, 1, 1)
    rgb = (x * std + mean).clamp(0.0, 1.0).view(b, k, 3, h, w)
    log_rgb = torch.log(rgb + LOG_EPS)
    luminance = torch.log(rgb.mean(dim=2) + LOG_EPS)
    u = log_rgb[:, :, 0] - log_rgb[:, :, 1]
    v = log_rgb[:, :, 2] - log_rgb[:, :, 1]
    return torch.stack([luminance, u, v], dim=2).view(b, c, h, w)


class ChromaCentredConv2d(nn.Conv2d):
    """A Conv2d whose filters on the chroma input channels sum to zero over the window.

    The stored ``weight`` is unconstrained (same parameter names and shapes as `nn.Conv2d`, so
    state dicts load either way); the forward pass subtracts, per output channel and per chroma
    input channel, the mean of the k x k window. A constant offset on those channels (a white
    balance cast, after `log_chroma`) then adds nothing to the output.

    Padding replicates the border pixels instead of adding zeros: a zero pad would not shift
    with the cast, and the one-pixel ring at the border would see it.

    Args:
        chroma_channels: the input channels to centre, e.g. (1, 2, 4, 5) for two stacked images.
        Other arguments as `nn.Conv2d` (``padding_mode`` is always "replicate").
    """

    def __init__(self, *args, chroma_channels: tuple[int, ...], **kwargs) -> None:
        super().__init__(*args, **{**kwargs, "padding_mode": "replicate"})
        mask = torch.zeros(1, self.in_channels, 1, 1)
        mask[:, list(chroma_channels)] = 1.0
        # A buffer, not a parameter, and not saved: it is fixed by the configuration.
        self.register_buffer("chroma_mask", mask, persistent=False)

    def centred_weight(self) -> torch.Tensor:
        """(out, in, k, k): the weight with each chroma channel's window mean removed."""
        window_mean = self.weight.mean(dim=(2, 3), keepdim=True)
        return self.weight - self.chroma_mask * window_mean

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._conv_forward(x, self.centred_weight(), self.bias)


def chroma_channels_of(in_channels: int) -> tuple[int, ...]:
    """The u and v channels of `log_chroma` for `in_channels` = 3k stacked images."""
    return tuple(3 * i + c for i in range(in_channels // 3) for c in CHROMA_CHANNELS)
