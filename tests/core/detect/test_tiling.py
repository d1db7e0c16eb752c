import cv2
import numpy as np
import pytest

from core.detect.localise import density_map
from core.detect.tiling import (
    TilingConfig,
    crop_boxes_all_tracks,
    crop_density,
    crop_masks,
    paste_back,
    score_boxes,
    stitch_crops,
)

H, W = 540, 960


def track_mask(centre_x: int, near_half: int, bottom: int = H - 1, horizon: int = 200):
    mask = np.zeros((H, W), np.uint8)
    polygon = np.array(
        [
            [centre_x - near_half, bottom],
            [centre_x + near_half, bottom],
            [centre_x + 4, horizon],
            [centre_x - 4, horizon],
        ],
        np.int32,
    )
    cv2.fillPoly(mask, [polygon], 1)
    return mask


def position_image() -> np.ndarray:
    # red encodes x, green encodes y: a "detector" reading red/255 has a known answer everywhere
    xs = np.linspace(0, 255, W, dtype=np.float32)[None, :].repeat(H, 0)
    ys = np.linspace(0, 255, H, dtype=np.float32)[:, None].repeat(W, 1)
    return np.stack([xs, ys, np.zeros_like(xs)], axis=2).round().astype(np.uint8)


def red_scorer(crops: np.ndarray) -> np.ndarray:
    return crops[..., 0].astype(np.float32) / 255.0


def union_of(boxes, shape):
    covered = np.zeros(shape, bool)
    for b in boxes:
        covered[b.top : b.bottom, b.left : b.right] = True
    return covered


def test_stitched_map_equals_known_function_where_covered():
    image = position_image()
    mask = track_mask(W // 2, 150)
    config = TilingConfig(batch_size=3)
    boxes = crop_boxes_all_tracks(mask, config)
    assert len(boxes) >= 3
    anomaly, coverage = stitch_crops(image, boxes, red_scorer, config)
    assert anomaly.dtype == np.float32 and anomaly.shape == (H, W)
    np.testing.assert_array_equal(coverage, union_of(boxes, (H, W)))
    expected = image[..., 0].astype(np.float32) / 255.0
    # resampling a linear ramp down to 224 and back is exact up to edge pixels and rounding
    error = np.abs(anomaly - expected)[coverage]
    assert np.percentile(error, 99) < 0.01
    assert error.max() < 0.03
    assert not anomaly[~coverage].any()


def test_crops_cover_the_rail_mask_and_follow_the_seed_scale():
    mask = track_mask(W // 2, 150)
    boxes = crop_boxes_all_tracks(mask, TilingConfig(min_side=48))
    covered = union_of(boxes, mask.shape)
    rail = mask == 1
    assert (covered & rail).sum() / rail.sum() > 0.97
    for b in boxes:
        assert 0 <= b.left < b.right <= W and 0 <= b.top < b.bottom <= H
        assert b.width == b.height  # square, side 2 d (capped by the frame's shorter side)
    assert min(b.width for b in boxes) < 128  # reaches the far field below the seed's 128 px


def test_all_tracks_are_visited():
    ego = track_mask(W // 2, 120)
    side = track_mask(150, 60, bottom=H - 60, horizon=260)
    mask = np.maximum(ego, side)
    boxes = crop_boxes_all_tracks(mask, TilingConfig())
    ego_only = crop_boxes_all_tracks(ego, TilingConfig())
    assert len(boxes) > len(ego_only)
    assert any(b.right < W // 3 for b in boxes)  # some crop sits on the left-hand track
    covered = union_of(boxes, mask.shape)
    assert (covered & (side == 1)).sum() / side.sum() > 0.9


def test_empty_mask_gives_no_crops_and_no_coverage():
    boxes = crop_boxes_all_tracks(np.zeros((H, W), np.uint8))
    assert boxes == []
    anomaly, coverage = stitch_crops(position_image(), boxes, red_scorer)
    assert not coverage.any() and not anomaly.any()


def test_progress_is_reported_per_batch():
    mask = track_mask(W // 2, 150)
    config = TilingConfig(batch_size=2)
    boxes = crop_boxes_all_tracks(mask, config)
    calls = []
    stitch_crops(position_image(), boxes, red_scorer, config, lambda d, t: calls.append((d, t)))
    assert calls[-1] == (len(boxes), len(boxes))
    assert len(calls) == (len(boxes) + 1) // 2


def test_config_is_validated():
    with pytest.raises(ValueError, match="batch_size"):
        TilingConfig(batch_size=0)
    with pytest.raises(ValueError, match="even"):
        TilingConfig(crop_out=223)


def test_bad_scorer_output_is_refused():
    mask = track_mask(W // 2, 150)
    boxes = crop_boxes_all_tracks(mask)
    with pytest.raises(ValueError, match="score_batch"):
        stitch_crops(position_image(), boxes, lambda c: np.zeros((len(c), 10, 10), np.float32))


def test_paste_back_averages_or_keeps_the_highest_where_crops_overlap():
    boxes = [(0, 0, 10, 10), (5, 0, 15, 10)]
    maps = np.stack([np.full((4, 4), 0.2, np.float32), np.full((4, 4), 0.8, np.float32)])
    mean, coverage = paste_back(boxes, maps, (12, 20), "mean")
    high, _ = paste_back(boxes, maps, (12, 20), "max")
    assert coverage[:10, :15].all() and not coverage[10:].any() and not coverage[:, 15:].any()
    np.testing.assert_allclose(mean[:10, [0, 7, 12]], [[0.2, 0.5, 0.8]] * 10, atol=1e-6)
    np.testing.assert_allclose(high[:10, [0, 7, 12]], [[0.2, 0.8, 0.8]] * 10, atol=1e-6)
    with pytest.raises(ValueError, match="combine"):
        paste_back(boxes, maps, (12, 20), "median")
    with pytest.raises(ValueError, match="2 boxes but 1"):
        paste_back(boxes, maps[:1], (12, 20))


def test_score_boxes_and_crop_masks_cut_each_box_at_the_network_size():
    image, mask = position_image(), track_mask(W // 2, 150)
    boxes = crop_boxes_all_tracks(mask)
    maps = score_boxes(image, boxes, red_scorer, TilingConfig(batch_size=2))
    masks = crop_masks(mask, boxes, 224)
    assert maps.shape == masks.shape == (len(boxes), 224, 224) and maps.dtype == np.float32
    assert set(np.unique(masks)) <= {0, 1} and all(m.any() for m in masks)
    assert score_boxes(image, [], red_scorer).shape == (0, 224, 224)


def test_crop_density_keeps_the_crop_that_sees_the_obstacle():
    # Two crops at 1:1 scale overlap over an obstacle; the first scores it 1.0, the second,
    # which sees it at its edge, 0.3. Averaging the maps first would leave 0.65 there.
    boxes = [(0, 0, 224, 224), (100, 0, 324, 224)]
    maps = np.zeros((2, 224, 224), np.float32)
    maps[0, 100:110, 150:160] = 1.0
    maps[1, 100:110, 50:60] = 0.3
    masks = np.ones((2, 224, 224), np.uint8)
    rho = crop_density(boxes, maps, masks, (224, 324), 7)
    assert rho.shape == (224, 324) and rho.dtype == np.float32
    assert rho.max() == pytest.approx(1.0) and rho[104, 154] == pytest.approx(1.0)
    np.testing.assert_allclose(rho[:, :100], density_map(maps[0], masks[0], 7)[:, :100], atol=1e-6)
    averaged, _ = paste_back(boxes, maps, (224, 324), "mean")
    assert density_map(averaged, None, 7).max() == pytest.approx(0.65)
    # Each crop's own rail mask counts: off-rail scores of a crop are ignored.
    off_rail = masks.copy()
    off_rail[0, 100:110, 150:160] = 0
    assert crop_density(boxes, maps, off_rail, (224, 324), 7).max() < 0.5
    with pytest.raises(ValueError, match="crop masks"):
        crop_density(boxes, maps, masks[:1], (224, 324), 7)
