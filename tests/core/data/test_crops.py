import cv2
import numpy as np
import pytest

from core.data.crops import (
    CropBox,
    PolylinePair,
    compute_midpoints,
    crop_boxes_from_mask,
    crop_boxes_from_pairs,
    cut_crop,
    main_track_profile,
    scaled_box,
)


def test_compute_midpoints_tiny_case():
    left = [(0, 10), (0, 5), (0, 0)]
    right = [(4, 10), (4, 6), (4, 4), (4, 0)]  # more points: the "long" side
    mids = compute_midpoints(left, right)
    assert not mids.left_is_long
    # y=10 -> short 10; y=6 -> short 5 (|5-6| < |10-6|); y=4 -> short 5 (|0-4| > |5-4|); y=0 -> 0
    np.testing.assert_array_equal(mids.short[:, 1], [10, 5, 5, 0])
    np.testing.assert_array_equal(mids.points, [[2, 10], [2, 5], [2, 4], [2, 0]])
    np.testing.assert_allclose(mids.distances, [4, np.sqrt(17), np.sqrt(17), 4])


def test_compute_midpoints_seed_extra_pairs_on_first_point():
    short = [(0, 10), (0, 5), (0, 0)]
    long = [(4, 0), (4, 4), (4, 6), (4, 10)]
    clean = compute_midpoints(short, long)
    seed = compute_midpoints(short, long, seed_compatible=True)
    assert len(clean.points) == 4
    # The first long point (y=0) walks the short pointer over y=10 and y=5: two extra pairs.
    assert len(seed.points) == 6
    np.testing.assert_array_equal(seed.short[:3, 1], [10, 5, 0])


def test_compute_midpoints_rejects_bad_input():
    with pytest.raises(ValueError, match="non-empty"):
        compute_midpoints(np.zeros((0, 2)), [(0, 0)])


def _vertical_pair(x_left=400.0, x_right=500.0, height=600):
    ys = np.arange(height - 1, -1, -1, dtype=float)
    return PolylinePair(
        np.stack([np.full_like(ys, x_left), ys], 1), np.stack([np.full_like(ys, x_right), ys], 1)
    )


def test_crop_boxes_from_pairs_hand_computed():
    # d = 100 -> side 200; midpoint x = 450. Frame 1000 x 600.
    boxes = crop_boxes_from_pairs([_vertical_pair()], (1000, 600))
    # First box fully inside: bottom = y + 50 <= 600 -> y = 550; then spacing > 100 px each.
    assert [b.box for b in boxes] == [
        (350, 400, 550, 600),
        (350, 299, 550, 499),
        (350, 198, 550, 398),
        (350, 97, 550, 297),
    ]
    for b in boxes:
        assert b.rail_distance_px == 100
        # The midpoint sits a quarter of the side above the bottom edge.
        assert b.bottom - b.midpoint[1] == 50


def test_crop_boxes_min_side_and_main_rule():
    assert crop_boxes_from_pairs([_vertical_pair(400, 460)], (1000, 600)) == []  # side 120 < 128
    side = _vertical_pair(150, 250)  # not in the central third
    assert crop_boxes_from_pairs([side], (1000, 600)) == []
    assert len(crop_boxes_from_pairs([side], (1000, 600), main_only=False)) > 0
    # Tuples work as pairs too, and the order of the points does not matter (near -> far).
    flipped = (_vertical_pair().left[::-1], _vertical_pair().right[::-1])
    assert crop_boxes_from_pairs([flipped], (1000, 600))[0].box == (350, 400, 550, 600)


def test_shift_inside_covers_the_near_field():
    boxes = crop_boxes_from_pairs([_vertical_pair()], (1000, 600), shift_inside=True)
    assert boxes[0].box == (350, 400, 550, 600)
    assert boxes[0].midpoint[1] == 599  # kept its midpoint, box moved up


def _trapezoid(height=600, width=1000, top_y=200, bottom_half=150, top_half=50, bottom_y=599):
    mask = np.zeros((height, width), np.uint8)
    pts = np.array(
        [
            [500 - bottom_half, bottom_y],
            [500 + bottom_half, bottom_y],
            [500 + top_half, top_y],
            [500 - top_half, top_y],
        ],
        np.int32,
    )
    cv2.fillPoly(mask, [pts], 1)
    return mask


def test_crop_boxes_from_mask_on_trapezoid():
    mask = _trapezoid()
    boxes = crop_boxes_from_mask(mask)
    assert boxes
    for b in boxes:
        y = b.midpoint[1]
        expected = 2 * (50 + 100 * (y - 200) / 399)  # full width of the trapezoid at row y
        assert abs(b.rail_distance_px - expected) <= 3
        assert abs(b.midpoint[0] - 500) <= 1
        assert 0 <= b.left and b.right <= 1000 and 0 <= b.top and b.bottom <= 600
        assert b.width >= 128
    for a, b in zip(boxes, boxes[1:], strict=False):
        assert np.hypot(a.midpoint[0] - b.midpoint[0], a.midpoint[1] - b.midpoint[1]) > b.width / 2


def test_crop_boxes_from_mask_edge_cases():
    assert crop_boxes_from_mask(np.zeros((100, 100), np.uint8)) == []
    # A track that ends above the bottom edge is still found.
    floating = _trapezoid(bottom_y=450)
    assert crop_boxes_from_mask(floating, min_side=48)
    # Two tracks: the side one is ignored.
    two = _trapezoid()
    cv2.fillPoly(two, [np.array([[0, 599], [120, 599], [180, 300], [150, 300]], np.int32)], 1)
    assert all(abs(b.midpoint[0] - 500) <= 2 for b in crop_boxes_from_mask(two, min_side=48))


def test_profile_follows_main_track_through_a_switch():
    mask = _trapezoid()
    # A diverging branch glued to the right rail from row 450 upwards.
    cv2.fillPoly(mask, [np.array([[600, 450], [640, 450], [800, 250], [760, 250]], np.int32)], 1)
    profile = main_track_profile(mask)
    assert np.all(np.abs(profile.centres - 500) < 25)
    assert profile.widths.max() <= 305


def test_cut_crop_sizes_and_values():
    image = np.arange(100 * 100 * 3, dtype=np.uint32).reshape(100, 100, 3).astype(np.uint8)
    mask = (np.arange(100)[None, :] >= 50).astype(np.uint8).repeat(100, 0)
    box = CropBox(10, 10, 90, 90, (50, 70), 40)
    assert cut_crop(image, box, 32).shape == (32, 32, 3)
    small = cut_crop(mask, box, 32, nearest=True)
    assert small.shape == (32, 32) and set(np.unique(small)) == {0, 1}
    # Outside parts are zero-filled.
    padded = cut_crop(np.full((10, 10), 7, np.uint8), (-5, -5, 5, 5), 10, nearest=True)
    assert padded[0, 0] == 0 and padded[9, 9] == 7
    with pytest.raises(ValueError, match="empty"):
        cut_crop(image, (5, 5, 5, 9))


def test_scaled_box_keeps_the_midpoint_at_a_quarter_from_the_bottom():
    box = CropBox(100, 150, 200, 250, (150.0, 225.0), 50.0)  # the seed's box: side 2 d = 100
    same = scaled_box(box, 1.0, (400, 300))
    assert same.box == box.box
    wide = scaled_box(box, 2.0, (400, 300))
    assert wide.width == wide.height == 200
    assert wide.bottom - 225.0 == pytest.approx(0.25 * 200)  # midpoint 1/4 side above bottom
    assert (wide.left + wide.right) / 2 == pytest.approx(150.0)
    assert wide.midpoint == box.midpoint and wide.rail_distance_px == box.rail_distance_px
    assert scaled_box(box, 0.5, (400, 300)).width == 50
    assert scaled_box(box, 4.0, (400, 300)) is None  # would leave the frame
    with pytest.raises(ValueError):
        scaled_box(box, 0.0, (400, 300))
