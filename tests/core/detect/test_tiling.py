import cv2
import numpy as np
import pytest

from core.detect.tiling import TilingConfig, crop_boxes_all_tracks, stitch_crops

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
