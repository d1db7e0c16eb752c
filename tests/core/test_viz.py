import numpy as np
import pytest

from core import viz
from core.detect.localise import localise


def test_anomaly_visual_black_rail_white_anomaly_grey_ignored():
    scores = np.array([[0.0, 1.0, 0.5, 1.0]], np.float32)
    mask = np.array([[1, 1, 1, 0]], np.uint8)
    coverage = np.array([[True, True, False, True]])
    out = viz.anomaly_visual(scores, mask, coverage)
    assert out.dtype == np.uint8 and out.shape == (1, 4, 3)
    assert out[0, 0].tolist() == [0, 0, 0] and out[0, 1].tolist() == [255, 255, 255]
    assert out[0, 2].tolist() == list(viz.IGNORED_GREY) == out[0, 3].tolist()
    # a score of 0.5 on the rail stays distinguishable from ignored pixels
    half = viz.anomaly_visual(np.full((1, 1), 0.5, np.float32), np.ones((1, 1), np.uint8))
    assert half[0, 0].tolist() != list(viz.IGNORED_GREY)


def test_heatmap_uses_a_fixed_scale():
    low = viz.heatmap(np.full((2, 2), 0.2, np.float32))
    mixed = viz.heatmap(np.array([[0.2, 0.9], [0.0, 1.0]], np.float32))
    assert low.shape == (2, 2, 3) and low.dtype == np.uint8
    # the same value gets the same colour whatever else is in the image (no min-max stretch)
    np.testing.assert_array_equal(low[0, 0], mixed[0, 0])
    assert not np.array_equal(mixed[1, 0], mixed[1, 1])
    np.testing.assert_array_equal(viz.heatmap(np.full((1, 1), 2.0)), viz.heatmap(np.ones((1, 1))))


def test_detection_overlay_tints_only_detections_and_draws_boxes():
    image = np.full((60, 80, 3), 100, np.uint8)
    scores = np.zeros((60, 80), np.float32)
    scores[20:30, 30:45] = 1.0
    loc = localise(scores, None, 3, 0.5)
    out = viz.detection_overlay(image, loc)
    assert out.shape == image.shape and out.dtype == np.uint8
    changed = (out != image).any(axis=2)
    assert changed[25, 37]  # inside the detection
    assert not changed[55, 5]  # far from it
    np.testing.assert_array_equal(image, 100)  # input untouched
    nothing = localise(np.zeros((60, 80), np.float32), None, 3, 0.5)
    np.testing.assert_array_equal(viz.detection_overlay(image, nothing), image)


def test_mask_overlay_colours_only_the_mask():
    image = np.zeros((4, 4, 3), np.uint8)
    mask = np.zeros((4, 4), np.uint8)
    mask[1, 1] = 1
    out = viz.mask_overlay(image, mask, opacity=1.0, colour=(10, 20, 30))
    assert out[1, 1].tolist() == [10, 20, 30]
    assert out[0, 0].tolist() == [0, 0, 0]


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="shape"):
        viz.anomaly_visual(np.zeros((3, 3), np.float32), np.zeros((3, 4), np.uint8))
    with pytest.raises(ValueError, match="opacity"):
        viz.mask_overlay(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2)), opacity=2)
