import numpy as np
import pytest

from core.world import colour


def _mean_rgb(image):
    return image.reshape(-1, 3).astype(np.float64).mean(axis=0)


def test_white_balance_gains_keep_luminance_and_point_the_right_way():
    warm = colour.white_balance_gains(0.2, 0.0)
    cold = colour.white_balance_gains(-0.2, 0.0)
    green = colour.white_balance_gains(0.0, 0.2)
    for gains in (warm, cold, green):
        assert float(colour.LUMA @ gains) == pytest.approx(1.0, abs=1e-6)
    assert warm[0] > 1.0 > warm[2]
    assert cold[2] > 1.0 > cold[0]
    assert green[1] > green[0] and green[1] > green[2]
    assert np.allclose(colour.white_balance_gains(0.0, 0.0), 1.0)


def test_random_gains_are_deterministic_bounded_and_varied():
    draws = [colour.random_white_balance_gains(np.random.default_rng(i), 0.25) for i in range(200)]
    again = colour.random_white_balance_gains(np.random.default_rng(7), 0.25)
    assert np.array_equal(draws[7], again)
    gains = np.stack(draws)
    # Temperature and tint add up on one channel at most, plus the jitter and the normalisation.
    assert np.all(gains > np.exp(-0.6)) and np.all(gains < np.exp(0.6))
    assert np.allclose(gains @ colour.LUMA, 1.0, atol=1e-5)
    # Both directions of the temperature axis occur (blue light and amber light).
    assert (gains[:, 2] > gains[:, 0] * 1.1).mean() > 0.2
    assert (gains[:, 0] > gains[:, 2] * 1.1).mean() > 0.2


def test_apply_gains_casts_a_grey_image_and_keeps_dtype():
    grey = np.full((4, 5, 3), 100, np.uint8)
    cast = colour.apply_gains(grey, colour.white_balance_gains(-0.2, 0.0))
    assert cast.dtype == np.uint8 and cast.shape == grey.shape
    r, g, b = _mean_rgb(cast)
    assert b > g > r
    as_float = colour.apply_gains(grey.astype(np.float32), np.array([1.0, 1.0, 2.0]))
    assert as_float.dtype == np.float32 and np.allclose(as_float[..., 2], 200.0)


def test_hue_rotate_keeps_greys_and_luma_and_moves_colours():
    rng = np.random.default_rng(0)
    image = rng.integers(40, 200, (16, 16, 3)).astype(np.uint8)
    image[:8] = 120  # a grey half
    rotated = colour.hue_rotate(image, 90.0)
    assert rotated.dtype == np.uint8 and rotated.shape == image.shape
    assert np.array_equal(rotated[:8], image[:8])  # greys are unchanged
    luma = lambda x: x.astype(np.float64) @ colour.LUMA  # noqa: E731
    coloured = slice(8, None)
    assert np.abs(luma(rotated[coloured]) - luma(image[coloured])).max() <= 1.5  # rounding
    assert np.abs(rotated[coloured].astype(int) - image[coloured]).mean() > 10
    back = colour.hue_rotate(colour.hue_rotate(image.astype(np.float32), 40.0), -40.0)
    assert np.allclose(back, image, atol=1e-3)


def test_hue_rotation_by_half_a_turn_makes_green_magenta():
    green = np.zeros((2, 2, 3), np.float32)
    green[..., 1] = 0.5
    green[..., [0, 2]] = 0.1
    r, g, b = colour.hue_rotate(green, 180.0)[0, 0]
    assert r > 2 * g and b > 2 * g and r == pytest.approx(b, abs=1e-4)


def test_greyscale_gives_equal_channels_of_the_luma():
    image = np.random.default_rng(1).integers(0, 256, (6, 7, 3), dtype=np.uint8)
    grey = colour.greyscale(image)
    assert grey.dtype == np.uint8
    assert np.array_equal(grey[..., 0], grey[..., 1]) and np.array_equal(grey[..., 1], grey[..., 2])
    expected = np.rint(image.astype(np.float32) @ colour.LUMA)
    assert np.abs(grey[..., 0].astype(np.float32) - expected).max() <= 1


@pytest.mark.parametrize("bad", [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 3), np.int32)])
def test_bad_images_are_refused(bad):
    with pytest.raises(ValueError, match="image must"):
        colour.greyscale(bad)
