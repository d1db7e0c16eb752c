import numpy as np
import pytest

from core.world import effects as fx


@pytest.fixture
def images():
    rng = np.random.default_rng(0)
    as_uint8 = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    return as_uint8, as_uint8.astype(np.float32) / 255.0


def depth_map():
    return np.tile(np.linspace(1.0, 500.0, 60, dtype=np.float32), (40, 1))


EFFECTS = {
    "fog": lambda im: fx.fog(im, depth_map(), 0.01, (0.8, 0.8, 0.8)),
    "exposure_gamma": lambda im: fx.exposure_gamma(im, 1.3, 0.9),
    "colour_cast": lambda im: fx.colour_cast(im, (1.1, 1.0, 0.9), 0.8),
    "vignette": lambda im: fx.vignette(im, 0.5),
    "gaussian_blur": lambda im: fx.gaussian_blur(im, 1.5),
    "linear_motion_blur": lambda im: fx.linear_motion_blur(im, 5.0, 30.0),
    "zoom_blur": lambda im: fx.zoom_blur(im, 0.02, (30.0, 10.0)),
    "tone_contrast": lambda im: fx.tone_contrast(im, 1.8),
    "unsharp_mask": lambda im: fx.unsharp_mask(im, 1.0, 1.0),
    "shade": lambda im: fx.shade(im, np.full((40, 60), 0.5, np.float32)),
    "rain_streaks": lambda im: fx.rain_streaks(im, fx.make_rain_streaks(0, (60, 40), 20.0, 10.0)),
    "sensor_noise": lambda im: fx.sensor_noise(im, np.random.default_rng(1), 3.0, 1.0),
    "jpeg": lambda im: fx.jpeg(im, 70),
}


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_effect_keeps_dtype_shape_range(name, images):
    for image in images:
        before = image.copy()
        out = EFFECTS[name](image)
        assert out.shape == image.shape and out.dtype == image.dtype
        np.testing.assert_array_equal(image, before)  # input untouched
        if out.dtype == np.uint8:
            assert out.min() >= 0 and out.max() <= 255
        else:
            assert np.isfinite(out).all() and out.min() >= -0.5 and out.max() <= 1.5


def test_fog_fades_far_pixels_to_fog_colour():
    image = np.zeros((2, 2, 3), np.float32)
    depth = np.array([[0.0, 1e9], [10.0, np.inf]], np.float32)
    out = fx.fog(image, depth, 0.01, (1.0, 0.5, 0.0))
    np.testing.assert_allclose(out[0, 0], 0.0)
    np.testing.assert_allclose(out[0, 1], [1.0, 0.5, 0.0])
    np.testing.assert_allclose(out[1, 0], np.array([1.0, 0.5, 0.0]) * (1 - np.exp(-0.1)), rtol=1e-5)


def test_vignette_darkens_corners_not_centre():
    out = fx.vignette(np.ones((41, 61, 3), np.float32), 0.4)
    assert out[20, 30].mean() == pytest.approx(1.0, abs=1e-3)
    assert out[0, 0].mean() == pytest.approx(0.6, abs=0.02)


def test_headlight_gain_is_a_forward_cone():
    x = np.array([0.0, 0.0, 10.0, 0.0])
    y = np.array([20.0, 300.0, 20.0, -5.0])
    gain = fx.headlight_gain(x, y, 1.0)
    assert gain[0] > gain[1] > 0 and gain[0] > gain[2] and gain[3] == 0


def test_bad_parameters_raise():
    image = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="quality"):
        fx.jpeg(image, 0)
    with pytest.raises(ValueError, match="shape"):
        fx.vignette(np.zeros((4, 4), np.uint8), 0.2)
    with pytest.raises(ValueError, match="density"):
        fx.fog(image, np.zeros((4, 4)), -1.0, (0, 0, 0))


def test_tone_contrast_keeps_ends_pivot_and_hue_and_stretches_about_the_pivot():
    grey = np.linspace(0.0, 1.0, 11, dtype=np.float32)
    image = np.repeat(np.repeat(grey[None, :, None], 3, axis=2), 2, axis=0)  # (2, 11, 3) greys
    punchy = fx.tone_contrast(image, 2.0, pivot=0.3)[0, :, 0]
    assert punchy[0] == 0.0 and punchy[-1] == pytest.approx(1.0)
    assert fx.tone_contrast(np.full((1, 1, 3), 0.3, np.float32), 2.0, pivot=0.3)[0, 0, 0] == (
        pytest.approx(0.3)
    )
    assert punchy[1] < 0.1 and punchy[6] > 0.6  # 0.1 darker, 0.6 brighter than before
    flat = fx.tone_contrast(image, 0.6, pivot=0.3)[0, :, 0]
    assert flat[1] > 0.1 and flat[6] < 0.6
    assert np.all(np.diff(punchy) > 0) and np.all(np.diff(flat) > 0)  # monotone
    colour = np.array([[[0.30, 0.20, 0.10]]], np.float32)
    out = fx.tone_contrast(colour, 2.0)[0, 0]
    np.testing.assert_allclose(out / out.sum(), colour[0, 0] / colour[0, 0].sum(), rtol=1e-5)
    with pytest.raises(ValueError):
        fx.tone_contrast(image, 0.0)


def test_unsharp_mask_lifts_edges_and_fine_texture():
    step = np.zeros((20, 20, 3), np.float32)
    step[:, 10:] = 0.6
    out = fx.unsharp_mask(step, 1.0, 1.0)
    assert (
        out[5, 10, 0] > 0.6 and out[5, 9, 0] == 0.0
    )  # overshoot on the bright side (clipped at 0)
    assert np.allclose(out[5, :5], 0.0) and np.allclose(out[5, 16:], 0.6, atol=1e-3)
    np.testing.assert_array_equal(fx.unsharp_mask(step, 0.0), step)
    np.testing.assert_array_equal(fx.unsharp_mask(step, 1.0, 0.1), step)  # too fine to matter


def test_zoom_blur_uses_more_copies_for_longer_smears():
    rng = np.random.default_rng(0)
    image = rng.random((64, 64, 3)).astype(np.float32)
    few = fx.zoom_blur(image, 0.5, (0.0, 0.0), steps=6)
    auto = fx.zoom_blur(image, 0.5, (0.0, 0.0))
    many = fx.zoom_blur(image, 0.5, (0.0, 0.0), steps=24)
    # About 45 px of smear (89 px corner distance x 0.5): the automatic count is the 24-copy
    # streak, not 6 ghost copies.
    np.testing.assert_allclose(auto, many, atol=1e-6)
    assert np.abs(few - many).mean() > 1e-3


def test_down_up_keeps_shape_and_removes_fine_detail():
    import cv2

    checker = (np.indices((48, 48)).sum(axis=0) % 2 * 255).astype(np.uint8)
    image = np.repeat(checker[..., None], 3, axis=2)
    for cubic in (False, True):
        soft = fx.down_up(image, 2.0, cubic=cubic)
        assert soft.shape == image.shape and soft.dtype == np.uint8
        before = cv2.Laplacian(image[..., 0].astype(np.float64), cv2.CV_64F).var()
        after = cv2.Laplacian(soft[..., 0].astype(np.float64), cv2.CV_64F).var()
        assert after < 0.05 * before  # a one-pixel checkerboard averages to flat grey
    with pytest.raises(ValueError, match="factor"):
        fx.down_up(image, 1.0)
