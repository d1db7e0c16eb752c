import numpy as np
import pytest

from core.teach import (
    click_to_pixel,
    colour_for,
    draw_receptive_fields,
    enlarge,
    extract_patch,
    patch_box,
    patch_sheet,
    shrink_to_width,
    side_by_side,
)


def _ramp(h: int, w: int) -> np.ndarray:
    values = (np.arange(h * w) % 251).reshape(h, w).astype(np.uint8)
    return np.repeat(values[..., None], 3, axis=2)


def test_patch_box_centred_and_odd():
    assert patch_box((10, 20), 21) == (0, 10, 21, 31)
    left, top, right, bottom = patch_box((0, 0), 13)
    assert (right - left, bottom - top) == (13, 13) and left == -6
    with pytest.raises(ValueError):
        patch_box((0, 0), 0)


def test_extract_patch_inside_matches_slice():
    image = _ramp(40, 50)
    patch = extract_patch(image, (25, 20), 13)
    assert patch.shape == (13, 13, 3)
    assert (patch == image[14:27, 19:32]).all()


def test_extract_patch_pads_outside_with_grey():
    image = np.zeros((10, 10, 3), np.uint8)
    patch = extract_patch(image, (0, 0), 5)
    assert (patch[:2] == 128).all() and (patch[:, :2] == 128).all()
    assert (patch[2:, 2:] == 0).all()


def test_enlarge_nearest_integer_factor():
    patch = np.arange(4, dtype=np.uint8).reshape(2, 2, 1).repeat(3, axis=2)
    big = enlarge(patch, 4)
    assert big.shape == (8, 8, 3)
    assert (big[:4, :4] == 0).all() and (big[4:, 4:] == 3).all()
    with pytest.raises(ValueError):
        enlarge(patch, 0)


def test_draw_receptive_fields_outlines_each_square():
    image = np.zeros((60, 60, 3), np.uint8)
    drawn = draw_receptive_fields(image, (30, 30), [13, 51])
    assert not image.any()  # the input is not touched
    assert tuple(drawn[24, 30]) == colour_for(13)  # top edge of the 13 px square: row 30 - 6
    assert tuple(drawn[5, 30]) == colour_for(51)  # top edge of the 51 px square: row 30 - 25
    assert not drawn[30, 30].any()  # the centre stays clear


def test_click_to_pixel_scales_displayed_coordinates():
    click = {"x": 50, "y": 25, "width": 100, "height": 50}
    assert click_to_pixel(click, (1080, 1920)) == (960, 540)
    assert click_to_pixel({"x": 500, "y": -3, "width": 100, "height": 50}, (10, 20)) == (19, 0)


def test_side_by_side_with_captions_pads_short_tiles():
    tiles = [np.zeros((8, 5, 3), np.uint8), np.zeros((6, 7, 3), np.uint8)]
    sheet = side_by_side(tiles, ["a", "b"], gap_px=2)
    assert sheet.shape[1] == 5 + 2 + 7 and sheet.shape[0] > 8
    assert (sheet[-8:, 5:7] == 255).all()  # the gap
    assert (sheet[-2:, 7:] == 255).all() and not sheet[-8:-2, 7:].any()  # padded below
    with pytest.raises(ValueError, match="captions"):
        side_by_side(tiles, ["only one"])


def test_patch_sheet_keeps_relative_sizes():
    image = _ramp(100, 100)
    sheet = patch_sheet(image, (50, 50), [13, 51], width_px=102)  # zoom 2
    caption_height = sheet.shape[0] - 102
    assert sheet.shape[1] == 26 + 10 + 102
    assert tuple(sheet[caption_height, 0]) == colour_for(13)  # framed in its colour
    assert tuple(sheet[caption_height + 30, 0]) == (255, 255, 255)  # 26 px tall, then padding


def test_shrink_to_width_never_enlarges():
    image = np.zeros((100, 400, 3), np.uint8)
    assert shrink_to_width(image, 200).shape == (50, 200, 3)
    assert shrink_to_width(image, 800) is image


def test_pipeline_steps_follow_the_paper_order():
    from core.detect.localise import localise
    from core.teach import pipeline_steps

    image = np.zeros((32, 32, 3), np.uint8)
    rail_mask = np.zeros((32, 32), np.uint8)
    rail_mask[:, 8:24] = 1
    anomaly_map = np.zeros((32, 32), np.float32)
    anomaly_map[12:19, 12:19] = 1.0  # one 7x7 blob on the rails
    found = localise(anomaly_map, rail_mask, 7, 0.5)
    steps = pipeline_steps(image, anomaly_map, rail_mask, found, density_kernel=7, threshold=0.5)
    assert [s.title.split(" ")[0] for s in steps] == [
        "Input", "Anomaly", "Density", "Thresholded", "Detection"
    ]  # fmt: skip
    assert all(s.image.shape == (32, 32, 3) and s.image.dtype == np.uint8 for s in steps)
    assert "found 1 region" in steps[-1].explanation
    # Off-rail pixels are grey in the anomaly panel; the blob centre is white.
    assert tuple(steps[1].image[15, 15]) == (255, 255, 255)
    assert steps[1].image[0, 0, 0] not in (0, 255)

    speck = np.zeros((32, 32), np.float32)
    speck[14:17, 14:17] = 1.0  # 3x3 px: density at most 9 / 49 = 0.18 with K = 7
    nothing = localise(speck, rail_mask, 7, 0.5)
    last = pipeline_steps(image, speck, rail_mask, nothing, density_kernel=7, threshold=0.5)[-1]
    assert "nothing found: peak density 0.18" in last.explanation
