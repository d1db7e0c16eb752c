"""Losses of the auto-encoders (seed spec §5.3, §5.4): MSE, SSIM, conditional GAN, histograms.

Images here are (B, 3, H, W) tensors in the tanh range [-1, 1] (``2 * rgb - 1``) unless a function
says otherwise. Every loss is a plain function returning a scalar tensor (mean over the batch).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# The seed's SSIM window (torchgeometry ``SSIM(11)``): 11 x 11 Gaussian, sigma 1.5 px.
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
# Range of tanh-space images: the seed passed max_val = 1 for [-1, 1] data (spec §5.3, a quirk).
TANH_RANGE = 2.0


def mse_loss(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error over all elements (the seed's ``w_mse`` term, tanh space)."""
    _same_shape(output, target)
    return F.mse_loss(output, target)


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    """(size, size) Gaussian weights summing to 1."""
    if size < 1 or size % 2 == 0 or sigma <= 0:
        raise ValueError(f"need an odd size >= 1 and sigma > 0, got {size}, {sigma}")
    coords = torch.arange(size, dtype=torch.float64) - size // 2
    g = torch.exp(-(coords**2) / (2 * sigma**2))
    g = g / g.sum()
    return (g[:, None] * g[None, :]).float()


def ssim_map(
    x: torch.Tensor,
    y: torch.Tensor,
    *,
    data_range: float = TANH_RANGE,
    window: int = SSIM_WINDOW,
    sigma: float = SSIM_SIGMA,
) -> torch.Tensor:
    """Per-pixel, per-channel SSIM (Wang et al. 2004) with a Gaussian window.

    Local means, variances and covariance come from a depthwise Gaussian filter with reflected
    borders (the seed zero-padded, which drags border means to 0 and makes the border of the
    SSIM AE's map light up on every image).

    Args:
        x: (B, C, H, W) image.
        y: (B, C, H, W) image on the same scale.
        data_range: max - min of that scale: 2 for tanh space, 1 for [0, 1], 255 for uint8
            (C1 = (0.01 L)^2, C2 = (0.03 L)^2; the seed used L = 1 on [-1, 1] data).
        window: side of the Gaussian window, px (odd).
        sigma: its standard deviation, px.

    Returns:
        (B, C, H, W) SSIM in [-1, 1], 1 where x and y agree locally.
    """
    _same_shape(x, y)
    if x.ndim != 4:
        raise ValueError(f"expected (B, C, H, W) images, got {tuple(x.shape)}")
    channels = x.shape[1]
    kernel = gaussian_window(window, sigma).to(x)[None, None].expand(channels, 1, window, window)
    pad = window // 2
    if min(x.shape[-2:]) <= pad:
        raise ValueError(f"images of {tuple(x.shape[-2:])} px are too small for a {window} window")

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(F.pad(t, (pad,) * 4, mode="reflect"), kernel, groups=channels)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x**2
    var_y = blur(y * y) - mu_y**2
    cov = blur(x * y) - mu_x * mu_y
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    numerator = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    return numerator / ((mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2))


def ssim_loss(
    output: torch.Tensor, target: torch.Tensor, *, data_range: float = TANH_RANGE
) -> torch.Tensor:
    """mean(clamp(1 - SSIM, 0, 1) / 2): the seed's SSIM loss (in [0, 0.5]), right data range."""
    return (1 - ssim_map(output, target, data_range=data_range)).clamp(0, 1).mean() / 2


def discriminator_loss(
    real_logits: torch.Tensor, fake_logits: torch.Tensor, *, real_label: float = 0.9
) -> torch.Tensor:
    """The discriminator's BCE: real -> `real_label` (one-sided smoothing 0.9), fake -> 0.

    Each half weighs 1/2, as the seed's two ``(w_gan / 2)`` terms (spec §5.3).

    Shapes:
        real_logits, fake_logits: (B, 1) logits of "real".
    """
    if not 0.0 < real_label <= 1.0:
        raise ValueError(f"real_label must be in (0, 1], got {real_label}")
    real = F.binary_cross_entropy_with_logits(real_logits, torch.full_like(real_logits, real_label))
    fake = F.binary_cross_entropy_with_logits(fake_logits, torch.zeros_like(fake_logits))
    return 0.5 * (real + fake)


def generator_adversarial_loss(fake_logits: torch.Tensor) -> torch.Tensor:
    """The generator's BCE against "real" (label 1, no smoothing), as the seed."""
    return F.binary_cross_entropy_with_logits(fake_logits, torch.ones_like(fake_logits))


# --------------------------------------------------------------------------------------------
# Histogram losses (seed spec §5.4, after DeepHist)

# Rows of the RGB -> YUV matrix; U and V are then rescaled to [0, 1].
_YUV = (
    (0.299, 0.587, 0.114),
    (-0.14714119, -0.28886916, 0.43601035),
    (0.61497538, -0.51496512, -0.10001026),
)


def rgb_to_yuv(rgb: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1] -> YUV, each in [0, 1] (U / 0.872 + 0.5, V / 1.23 + 0.5)."""
    like = {"dtype": rgb.dtype, "device": rgb.device}
    yuv = torch.einsum("ij,bjhw->bihw", torch.tensor(_YUV, **like), rgb)
    scale = torch.tensor([1.0, 1 / (2 * 0.436), 1 / (2 * 0.615)], **like)
    shift = torch.tensor([0.0, 0.5, 0.5], **like)
    return yuv * scale.view(1, 3, 1, 1) + shift.view(1, 3, 1, 1)


def soft_memberships(values: torch.Tensor, bins: int = 256) -> torch.Tensor:
    """Differentiable bin memberships phi_k(v) of values in [0, 1] (spec §5.4 step 3).

    phi_k(v) = sigmoid((v - mu_k + L/2) / W) - sigmoid((v - mu_k - L/2) / W), with L = 1 / bins,
    mu_k = (k + 1/2) L and W = L / 2.5: about 1 inside bin k, about 0 elsewhere.

    Shapes:
        values: (..., P) -> (..., bins, P).
    """
    width = 1.0 / bins
    centres = (torch.arange(bins, dtype=values.dtype, device=values.device) + 0.5) * width
    diff = values.unsqueeze(-2) - centres[:, None]
    return torch.sigmoid((diff + width / 2) / (width / 2.5)) - torch.sigmoid(
        (diff - width / 2) / (width / 2.5)
    )


def _histogram_inputs(
    output: torch.Tensor,
    target: torch.Tensor,
    max_pixels: int | None,
    generator: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tanh-space images -> YUV in [0, 1] as (B * 3, P) rows, on at most `max_pixels` shared pixels.

    The soft histograms cost B x 3 x bins x P activations per image (about 51 MB per 224 px image
    at 256 bins), so a random subset of pixels (the same for output and target, so the joint
    histogram pairs them) estimates the histograms without bias at a fraction of the memory.
    """
    _same_shape(output, target)
    yuv_out = rgb_to_yuv((output + 1) / 2).flatten(2)
    yuv_tgt = rgb_to_yuv((target + 1) / 2).flatten(2)
    pixels = yuv_out.shape[-1]
    if max_pixels is not None and pixels > max_pixels:
        keep = torch.randperm(pixels, generator=generator, device=output.device)[:max_pixels]
        yuv_out, yuv_tgt = yuv_out[..., keep], yuv_tgt[..., keep]
    return yuv_out.flatten(0, 1), yuv_tgt.flatten(0, 1)


def emd_loss(
    output: torch.Tensor,
    target: torch.Tensor,
    *,
    bins: int = 256,
    max_pixels: int | None = 4096,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Sum over bins of the squared CDF difference of soft YUV histograms (spec §5.4 step 5).

    This is the seed's "EMD": a Cramér-type distance (squared), not the L1 earth mover's
    distance. Mean over images and channels.
    """
    out, tgt = _histogram_inputs(output, target, max_pixels, generator)
    return ((soft_cdf(out, bins) - soft_cdf(tgt, bins)) ** 2).sum(-1).mean()


def soft_cdf(values: torch.Tensor, bins: int = 256) -> torch.Tensor:
    """CDF of the soft histogram, CDF[k] = sum_{j <= k} mean_P phi_j, in one sigmoid per bin.

    Neighbouring bins share their edges e_j = j / bins, so the sum telescopes:
    sum_{j <= k} phi_j(v) = sigmoid(v / W) - sigmoid((v - e_{k+1}) / W); this halves the cost of
    cumulating `soft_memberships` and is the same function.

    Shapes:
        values: (N, P) in [0, 1] -> (N, bins).
    """
    width = 1.0 / bins
    upper = torch.arange(1, bins + 1, dtype=values.dtype, device=values.device) * width
    kernel = width / 2.5
    below = torch.sigmoid(values / kernel).mean(-1, keepdim=True)
    return below - torch.sigmoid((values.unsqueeze(-2) - upper[:, None]) / kernel).mean(-1)


def mutual_information_loss(
    output: torch.Tensor,
    target: torch.Tensor,
    *,
    bins: int = 256,
    max_pixels: int | None = 4096,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """1 - I(out; target) / H(out, target) from soft joint YUV histograms (spec §5.4 step 6).

    I = sum P log(P / (h_out h_tgt + eps) + eps) and H = -sum P log(P + eps) over the bins x bins
    joint histogram P (a matrix product of the memberships), eps the float32 machine epsilon.
    Lower is better; the soft bins spread each value over neighbouring bins, so even identical
    images score above 0 (about 0.45 for uniform noise). Mean over images and channels.
    """
    out, tgt = _histogram_inputs(output, target, max_pixels, generator)
    phi_out = soft_memberships(out, bins)  # (N, bins, P)
    phi_tgt = soft_memberships(tgt, bins)
    pixels = out.shape[-1]
    joint = phi_out @ phi_tgt.transpose(1, 2) / pixels  # (N, bins, bins)
    h_out, h_tgt = phi_out.mean(-1), phi_tgt.mean(-1)
    eps = torch.finfo(torch.float32).eps
    marginals = h_out[:, :, None] * h_tgt[:, None, :]
    information = (joint * torch.log(joint / (marginals + eps) + eps)).sum((1, 2))
    entropy = -(joint * torch.log(joint + eps)).sum((1, 2))
    return (1 - information / entropy.clamp_min(eps)).mean()


def _same_shape(a: torch.Tensor, b: torch.Tensor) -> None:
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {tuple(a.shape)} vs {tuple(b.shape)}")


__all__ = [
    "discriminator_loss",
    "emd_loss",
    "gaussian_window",
    "generator_adversarial_loss",
    "mse_loss",
    "mutual_information_loss",
    "rgb_to_yuv",
    "soft_cdf",
    "soft_memberships",
    "ssim_loss",
    "ssim_map",
]
