import numpy as np
import pytest

from core.mask_edit import (
    ADD,
    ADD_COLOUR,
    ERASE,
    ERASE_COLOUR,
    CanvasFit,
    MaskHistory,
    apply_labels,
    canvas_size,
    classify_strokes,
    css_colour,
    fill_polygon,
    labels_on_image,
    merge_canvas,
)


def _raster(h: int, w: int) -> np.ndarray:
    return np.zeros((h, w, 4), dtype=np.uint8)


def _paint(raster: np.ndarray, rows: slice, cols: slice, rgb, alpha: int = 153) -> None:
    raster[rows, cols, :3] = rgb
    raster[rows, cols, 3] = alpha


def test_classify_strokes_by_colour_and_alpha():
    raster = _raster(4, 6)
    _paint(raster, slice(0, 2), slice(0, 3), ADD_COLOUR)
    _paint(raster, slice(2, 4), slice(3, 6), ERASE_COLOUR)
    _paint(raster, slice(0, 1), slice(5, 6), ADD_COLOUR, alpha=10)  # a faint anti-aliased edge
    labels = classify_strokes(raster)
    assert (labels[0:2, 0:3] == ADD).all()
    assert (labels[2:4, 3:6] == ERASE).all()
    assert labels[0, 5] == 0
    assert np.count_nonzero(labels) == 12


def test_classify_strokes_rejects_rgb():
    with pytest.raises(ValueError, match="RGBA"):
        classify_strokes(np.zeros((4, 4, 3), np.uint8))


def test_erase_stroke_over_add_stroke_wins():
    # A 0.6-opacity magenta stroke painted over green: the blend is closer to magenta.
    blend = tuple(round(0.6 * e + 0.4 * a) for a, e in zip(ADD_COLOUR, ERASE_COLOUR, strict=True))
    raster = _raster(1, 1)
    _paint(raster, slice(0, 1), slice(0, 1), blend, alpha=214)
    assert classify_strokes(raster)[0, 0] == ERASE


def test_labels_on_image_downscaled_canvas():
    # Canvas at half the image size: one canvas pixel covers a 2x2 image block.
    labels = np.zeros((3, 4), np.int8)
    labels[1, 2] = ADD
    on_image = labels_on_image(labels, CanvasFit.stretched((4, 3), (6, 8)), (6, 8))
    assert on_image.shape == (6, 8)
    assert np.argwhere(on_image == ADD).tolist() == [[2, 4], [2, 5], [3, 4], [3, 5]]


def test_labels_on_image_with_offset_leaves_outside_untouched():
    # "contain" fit: the image occupies canvas columns 2..5 only.
    labels = np.full((4, 8), ADD, np.int8)
    fit = CanvasFit.from_component(
        {"scale_x": 1.0, "scale_y": 1.0, "offset_x": 2.0, "offset_y": 0.0}, (8, 4), (4, 4)
    )
    assert (labels_on_image(labels, fit, (4, 4)) == ADD).all()
    shifted = CanvasFit(scale_x=1.0, scale_y=1.0, offset_x=6.0)
    on_image = labels_on_image(labels, shifted, (4, 4))
    assert (on_image[:, :2] == ADD).all() and (on_image[:, 2:] == 0).all()


def test_fit_from_component_converts_background_scale_to_image_scale():
    # The app hands the canvas a 720x405 background made from a 1920x1080 image: the component
    # reports scale 1 against that background, which is 0.375 canvas px per image px.
    fit = CanvasFit.from_component(
        {"natural_width": 720, "natural_height": 405, "scale_x": 1.0, "scale_y": 1.0,
         "offset_x": 0.0, "offset_y": 0.0},
        (720, 405),
        (1080, 1920),
    )  # fmt: skip
    assert fit.scale_x == pytest.approx(0.375) and fit.scale_y == pytest.approx(0.375)
    labels = np.zeros((405, 720), np.int8)
    labels[-10:, 300:420] = ERASE  # a stroke across the bottom middle of the canvas
    on_image = labels_on_image(labels, fit, (1080, 1920))
    rows, cols = np.nonzero(on_image == ERASE)
    assert rows.min() >= 1080 - 27 and rows.max() == 1079
    assert cols.min() == 800 and cols.max() == 1119


def test_apply_labels_adds_and_erases_without_mutating():
    mask = np.array([[1, 1, 0], [0, 0, 0]], np.uint8)
    labels = np.array([[ERASE, 0, ADD], [0, ADD, 0]], np.int8)
    edited = apply_labels(mask, labels)
    assert edited.tolist() == [[0, 1, 1], [0, 1, 0]]
    assert mask.tolist() == [[1, 1, 0], [0, 0, 0]]


def test_merge_canvas_upscaled_canvas_round_trip():
    mask = np.zeros((10, 20), np.uint8)
    mask[:, 5:10] = 1
    raster = _raster(20, 40)  # canvas at twice the image size
    _paint(raster, slice(0, 20), slice(30, 40), ADD_COLOUR)  # image columns 15..19
    _paint(raster, slice(0, 10), slice(10, 20), ERASE_COLOUR)  # image rows 0..4, columns 5..9
    merged = merge_canvas(mask, raster)
    assert merged[:, 15:].all() and not merged[:, 10:15].any()
    assert not merged[:5, 5:10].any() and merged[5:, 5:10].all()
    assert merge_canvas(mask, None).tolist() == mask.tolist()


def test_fill_polygon_add_and_subtract():
    mask = np.zeros((10, 10), np.uint8)
    square = np.array([[2, 2], [7, 2], [7, 7], [2, 7]], float)
    added = fill_polygon(mask, square, 1)
    assert added[2:8, 2:8].all() and added.sum() == 36
    removed = fill_polygon(added, np.array([[2, 2], [4, 2], [4, 4], [2, 4]], float), 0)
    assert removed.sum() == 36 - 9
    with pytest.raises(ValueError, match="N >= 3"):
        fill_polygon(mask, square[:2], 1)


def test_canvas_size_keeps_aspect_and_bounds():
    assert canvas_size((1080, 1920)) == (720, 405)
    assert canvas_size((224, 224)) == (448, 448)
    assert canvas_size((500, 600)) == (600, 500)
    with pytest.raises(ValueError):
        canvas_size((0, 10))


def test_css_colour():
    assert css_colour((1, 2, 3), 0.5) == "rgba(1, 2, 3, 0.5)"


def test_mask_history_undo_order_and_depth():
    history = MaskHistory(max_depth=2)
    assert history.pop() is None and not history.can_undo
    masks = [np.full((3, 5), i % 2, np.uint8) for i in range(3)]
    masks[2][1, 2] = 0
    for mask in masks:
        history.push(mask)
    assert len(history) == 2
    assert history.pop().tolist() == masks[2].tolist()
    assert history.pop().tolist() == masks[1].tolist()
    assert history.pop() is None
