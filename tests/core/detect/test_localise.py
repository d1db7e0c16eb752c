import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from core.detect.localise import (
    THRESHOLDS,
    density_map,
    localise,
    localise_density,
    sweep_density,
    sweep_thresholds,
)


def blob_map(shape=(7, 7), rows=slice(2, 5), cols=slice(3, 6), value=1.0) -> np.ndarray:
    scores = np.zeros(shape, dtype=np.float32)
    scores[rows, cols] = value
    return scores


def test_density_is_zero_padded_mean_and_matches_scipy():
    rng = np.random.default_rng(0)
    scores = rng.random((40, 57), dtype=np.float32)
    mask = (rng.random((40, 57)) > 0.3).astype(np.uint8)
    for k in (1, 3, 7, 21):
        ours = density_map(scores, mask, k)
        reference = uniform_filter((scores * mask).astype(np.float64), k, mode="constant")
        assert ours.dtype == np.float32
        np.testing.assert_allclose(ours, reference, atol=1e-7)


def test_zero_padding_at_the_border():
    scores = np.zeros((7, 7), dtype=np.float32)
    scores[0, 0] = 1.0
    density = density_map(scores, None, 3)
    # the corner window holds 4 image pixels of which one is 1: 1/9 with zero padding, not 1/4
    assert density[0, 0] == pytest.approx(1 / 9)
    full = density_map(np.ones((7, 7), np.float32), None, 3)
    assert full[0, 0] == pytest.approx(4 / 9) and full[0, 3] == pytest.approx(6 / 9)
    assert full[3, 3] == pytest.approx(1.0)


def test_one_blob_has_known_centroid():
    # 3x3 block of ones centred on (x=4, y=3): symmetric, so the centroid is that pixel
    result = localise(blob_map(), np.ones((7, 7), np.uint8), 3, 0.5)
    assert result.found
    assert result.centroid_xy == (4, 3)
    assert len(result.regions) == 1
    region = result.regions[0]
    assert region.centroid_xy == (4, 3)
    assert region.peak == pytest.approx(1.0)
    # density > 0.5 where the 3x3 window holds >= 5 ones: the inner cross of the block
    assert region.box == (3, 2, 6, 5)
    assert region.area_px == 5


def test_threshold_equal_to_max_density_is_no_detection():
    scores = blob_map(value=0.95)
    mask = np.ones((7, 7), np.uint8)
    assert localise(scores, mask, 1, 0.95).found is False  # ρ = s at K = 1, max ρ == θ
    assert localise(scores, mask, 1, 0.9499).found is True
    sweep = sweep_thresholds(scores, mask, 1, (0.9, 0.95))
    assert sweep.found.tolist() == [True, False]


def test_off_rail_scores_are_ignored():
    scores = blob_map()
    mask = np.zeros((7, 7), np.uint8)
    result = localise(scores, mask, 3, 0.05)
    assert not result.found and result.centroid_xy is None and result.max_density == 0.0
    assert not result.thresholded.any()


def test_two_separated_blobs_give_two_regions_and_one_merged_centroid():
    scores = np.zeros((20, 40), dtype=np.float32)
    scores[2:6, 2:6] = 1.0  # stronger blob, left
    scores[12:16, 30:34] = 0.8  # weaker blob, right
    result = localise(scores, None, 3, 0.5)
    assert len(result.regions) == 2
    first, second = result.regions
    assert first.peak > second.peak
    assert first.box[0] < 10 and second.box[0] > 25
    # paper centroid: one weighted mean over both blobs, so it falls between them
    cx, cy = result.centroid_xy
    assert first.centroid_xy[0] < cx < second.centroid_xy[0]
    assert first.centroid_xy[1] < cy < second.centroid_xy[1]


def test_centroid_is_floor_of_weighted_mean():
    scores = np.zeros((5, 8), dtype=np.float32)
    scores[2, 1] = 1.0
    scores[2, 2] = 1.0  # mean x = 1.5 -> floor 1
    result = localise(scores, None, 1, 0.5)
    assert result.centroid_xy == (1, 2)


def test_sweep_agrees_with_localise():
    rng = np.random.default_rng(3)
    scores = (rng.random((64, 64), dtype=np.float32) ** 3).astype(np.float32)
    scores[20:35, 10:30] = 0.97
    mask = np.zeros((64, 64), np.uint8)
    mask[5:60, 3:50] = 1
    sweep = sweep_thresholds(scores, mask, 11, THRESHOLDS)
    for theta, found, centroid in zip(THRESHOLDS, sweep.found, sweep.centroid_xy, strict=True):
        single = localise(scores, mask, 11, theta)
        assert single.found == found
        assert (single.centroid_xy or (-1, -1)) == tuple(centroid)
        assert sweep.max_density == single.max_density


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"density_kernel": 4}, "odd"),
        ({"density_kernel": 0}, "odd"),
        ({"threshold": 1.0}, "threshold"),
        ({"threshold": float("nan")}, "threshold"),
    ],
)
def test_bad_parameters_are_refused(kwargs, message):
    args = {"density_kernel": 3, "threshold": 0.5} | kwargs
    with pytest.raises(ValueError, match=message):
        localise(blob_map(), None, **args)


def test_bad_maps_are_refused():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        localise(blob_map() * 2, None, 3, 0.5)
    with pytest.raises(ValueError, match="shape"):
        localise(blob_map(), np.ones((6, 7), np.uint8), 3, 0.5)
    scores = blob_map()
    scores[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        localise(scores, None, 3, 0.5)


def test_inputs_are_not_mutated():
    scores = blob_map()
    mask = np.ones((7, 7), np.uint8)
    before = scores.copy()
    localise(scores, mask, 3, 0.2)
    np.testing.assert_array_equal(scores, before)


def test_localising_a_given_density_is_the_second_half_of_localise():
    rng = np.random.default_rng(3)
    scores = rng.random((30, 40), dtype=np.float32) ** 4
    scores[10:16, 20:27] = 0.95
    mask = np.ones((30, 40), np.uint8)
    whole = localise(scores, mask, 5, 0.6)
    split = localise_density(density_map(scores, mask, 5), 5, 0.6)
    assert split.found and split.regions == whole.regions
    assert (split.centroid_xy, split.max_density) == (whole.centroid_xy, whole.max_density)
    np.testing.assert_array_equal(split.thresholded, whole.thresholded)
    a = sweep_thresholds(scores, mask, 5, (0.3, 0.6, 0.99))
    b = sweep_density(density_map(scores, mask, 5), 5, (0.3, 0.6, 0.99))
    np.testing.assert_array_equal(a.found, b.found)
    np.testing.assert_array_equal(a.centroid_xy, b.centroid_xy)
    with pytest.raises(ValueError, match="density must be"):
        localise_density(np.zeros((2, 3, 4), np.float32), 5, 0.5)
