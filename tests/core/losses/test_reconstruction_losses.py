import math

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from core.losses.reconstruction import (
    discriminator_loss,
    emd_loss,
    gaussian_window,
    generator_adversarial_loss,
    mse_loss,
    mutual_information_loss,
    rgb_to_yuv,
    soft_cdf,
    soft_memberships,
    ssim_loss,
    ssim_map,
)


def test_mse_is_the_mean_of_squares():
    a = torch.zeros(1, 3, 2, 2)
    b = torch.tensor([1.0, -1.0, 2.0, 0.0]).view(1, 1, 2, 2).expand(1, 3, 2, 2)
    assert float(mse_loss(a, b)) == pytest.approx((1 + 1 + 4 + 0) / 4)
    with pytest.raises(ValueError, match="shapes differ"):
        mse_loss(a, torch.zeros(1, 3, 2, 3))


def test_gaussian_window_is_normalised_and_has_the_gaussian_profile():
    w = gaussian_window(11, 1.5)
    assert w.shape == (11, 11) and float(w.sum()) == pytest.approx(1.0)
    # Ratio centre / one step off-centre = exp(1 / (2 sigma^2)) along an axis.
    assert float(w[5, 5] / w[5, 6]) == pytest.approx(math.exp(1 / (2 * 1.5**2)), rel=1e-5)
    with pytest.raises(ValueError):
        gaussian_window(10, 1.5)


def test_ssim_of_constant_images_is_the_luminance_term():
    # Constant images: variances and covariance 0, so SSIM = (2ab + C1) / (a^2 + b^2 + C1).
    a, b, data_range = 0.2, 0.6, 1.0
    x = torch.full((1, 3, 16, 16), a)
    y = torch.full((1, 3, 16, 16), b)
    c1 = (0.01 * data_range) ** 2
    expected = (2 * a * b + c1) / (a * a + b * b + c1)
    assert torch.allclose(ssim_map(x, y, data_range=1.0), torch.tensor(expected), atol=1e-5)
    assert float(ssim_loss(x * 2 - 1, x * 2 - 1)) == pytest.approx(0.0, abs=1e-6)


def test_ssim_matches_scikit_image_away_from_the_border():
    rng = np.random.default_rng(0)
    x = rng.random((40, 40)).astype(np.float64)
    y = np.clip(x + rng.normal(0, 0.1, x.shape), 0, 1)
    _, reference = structural_similarity(
        x,
        y,
        data_range=1.0,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        full=True,
        truncate=3.5,
    )
    ours = ssim_map(
        torch.from_numpy(x)[None, None], torch.from_numpy(y)[None, None], data_range=1.0
    )[0, 0].numpy()
    inner = (slice(6, -6), slice(6, -6))  # borders differ: skimage and we pad differently
    assert np.allclose(ours[inner], reference[inner], atol=1e-6)


def test_ssim_data_range_matters():
    # The seed's quirk: L = 1 on [-1, 1] data makes C1, C2 four times too small.
    rng = torch.Generator().manual_seed(0)
    x = torch.rand(1, 3, 24, 24, generator=rng) * 2 - 1
    y = (x + 0.3 * torch.randn(1, 3, 24, 24, generator=rng)).clamp(-1, 1)
    assert not torch.allclose(ssim_map(x, y, data_range=2.0), ssim_map(x, y, data_range=1.0))


def test_gan_losses_match_hand_computed_bce():
    real = torch.tensor([[2.0]])
    fake = torch.tensor([[-1.0]])
    sig = lambda v: 1 / (1 + math.exp(-v))  # noqa: E731
    real_term = -(0.9 * math.log(sig(2.0)) + 0.1 * math.log(1 - sig(2.0)))
    fake_term = -math.log(1 - sig(-1.0))
    assert float(discriminator_loss(real, fake)) == pytest.approx(0.5 * (real_term + fake_term))
    assert float(generator_adversarial_loss(fake)) == pytest.approx(-math.log(sig(-1.0)))
    with pytest.raises(ValueError):
        discriminator_loss(real, fake, real_label=0.0)


def test_rgb_to_yuv_maps_white_grey_and_red():
    rgb = torch.tensor([[1.0, 1.0, 1.0], [0.5, 0.5, 0.5], [1.0, 0.0, 0.0]]).T.reshape(1, 3, 1, 3)
    yuv = rgb_to_yuv(rgb)[0, :, 0].T
    assert torch.allclose(yuv[0], torch.tensor([1.0, 0.5, 0.5]), atol=1e-6)
    assert torch.allclose(yuv[1], torch.tensor([0.5, 0.5, 0.5]), atol=1e-6)
    red = torch.tensor([0.299, -0.14714119 / 0.872 + 0.5, 0.61497538 / 1.23 + 0.5])
    assert torch.allclose(yuv[2], red, atol=1e-6)


def test_soft_memberships_peak_in_the_right_bin_and_sum_to_about_one():
    bins = 8
    values = torch.tensor([[0.0625, 0.5 + 0.0625]])  # the centres of bins 0 and 4
    phi = soft_memberships(values, bins)[0]  # (bins, 2)
    assert int(phi[:, 0].argmax()) == 0 and int(phi[:, 1].argmax()) == 4
    centre = 1 / (1 + math.exp(-1.25)) - 1 / (1 + math.exp(1.25))  # sigma(1.25) - sigma(-1.25)
    assert float(phi[4, 1]) == pytest.approx(centre, rel=1e-5)
    assert float(phi[:, 1].sum()) == pytest.approx(1.0, abs=1e-3)


def test_soft_cdf_is_the_cumulated_soft_histogram():
    values = torch.rand(4, 300, generator=torch.Generator().manual_seed(1))
    reference = soft_memberships(values, 32).mean(-1).cumsum(-1)
    assert torch.allclose(soft_cdf(values, 32), reference, atol=1e-6)


def test_emd_counts_the_bins_between_two_constant_images():
    grey_low, grey_high = torch.full((1, 3, 8, 8), -0.5), torch.full((1, 3, 8, 8), 0.5)
    # Grey 0.25 vs 0.75 in Y (U, V stay 0.5): CDFs differ by ~1 over the 128 bins between them.
    value = float(emd_loss(grey_low, grey_high, bins=256, max_pixels=None))
    assert value == pytest.approx(128 / 3, rel=0.02)  # mean over Y, U, V: only Y differs
    assert float(emd_loss(grey_low, grey_low, max_pixels=None)) == pytest.approx(0.0, abs=1e-9)


def _mi_reference(out: np.ndarray, tgt: np.ndarray, bins: int) -> float:
    """1 - I/H of one channel, straight from the formulas of seed spec §5.4 (numpy, float64)."""
    width = 1 / bins
    centres = (np.arange(bins) + 0.5) * width
    sig = lambda v: 1 / (1 + np.exp(-v))  # noqa: E731

    def phi(v):
        d = v[None, :] - centres[:, None]
        return sig((d + width / 2) / (width / 2.5)) - sig((d - width / 2) / (width / 2.5))

    p_out, p_tgt = phi(out), phi(tgt)
    joint = p_out @ p_tgt.T / len(out)
    marg = p_out.mean(1)[:, None] * p_tgt.mean(1)[None, :]
    eps = np.finfo(np.float32).eps
    information = np.sum(joint * np.log(joint / (marg + eps) + eps))
    entropy = -np.sum(joint * np.log(joint + eps))
    return 1 - information / entropy


def test_mutual_information_loss_matches_a_numpy_reference():
    rng = np.random.default_rng(2)
    grey_out = rng.random((1, 1, 6, 6))
    grey_tgt = np.clip(grey_out + rng.normal(0, 0.05, grey_out.shape), 0, 1)
    to_tanh = lambda g: torch.from_numpy(np.repeat(g, 3, axis=1) * 2 - 1)  # noqa: E731
    loss = float(
        mutual_information_loss(to_tanh(grey_out), to_tanh(grey_tgt), bins=16, max_pixels=None)
    )
    # Grey images: Y = the grey value; U and V are constant 0.5.
    y = _mi_reference(grey_out.ravel(), grey_tgt.ravel(), 16)
    uv = _mi_reference(np.full(36, 0.5), np.full(36, 0.5), 16)
    assert loss == pytest.approx((y + 2 * uv) / 3, rel=1e-5)


def test_mutual_information_is_lower_for_a_dependent_output():
    gen = torch.Generator().manual_seed(3)
    target = torch.rand(2, 3, 32, 32, generator=gen) * 2 - 1
    noise = torch.rand(2, 3, 32, 32, generator=gen) * 2 - 1
    close = (target + 0.02 * noise).clamp(-1, 1)
    assert float(mutual_information_loss(close, target)) < float(
        mutual_information_loss(noise, target)
    )


def test_histogram_pixel_subset_is_shared_by_output_and_target():
    # With a subset, identical images still give EMD 0 (the same pixels of both are kept).
    x = torch.rand(1, 3, 64, 64) * 2 - 1
    assert float(emd_loss(x, x.clone(), max_pixels=100)) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    "loss",
    [
        lambda a, b: ssim_loss(a, b),
        lambda a, b: emd_loss(a, b, bins=8, max_pixels=None),
        lambda a, b: mutual_information_loss(a, b, bins=8, max_pixels=None),
        lambda a, b: mse_loss(a, b),
    ],
    ids=["ssim", "emd", "mi", "mse"],
)
def test_gradients_match_finite_differences(loss):
    gen = torch.Generator().manual_seed(4)
    a = (torch.rand(1, 3, 12, 12, generator=gen, dtype=torch.float64) * 1.6 - 0.8).requires_grad_()
    b = torch.rand(1, 3, 12, 12, generator=gen, dtype=torch.float64) * 1.6 - 0.8
    assert torch.autograd.gradcheck(lambda t: loss(t, b), (a,), eps=1e-6, atol=1e-5)


def test_gan_loss_gradients_match_finite_differences():
    real = torch.randn(4, 1, dtype=torch.float64, requires_grad=True)
    fake = torch.randn(4, 1, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(discriminator_loss, (real, fake))
    assert torch.autograd.gradcheck(generator_adversarial_loss, (fake,))
