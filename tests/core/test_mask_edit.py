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


# ---------------------------------------------------------------------------------------------
# Label page additions: redo, inks on two layers, shapes from points, canvas objects


def test_mask_history_undo_redo_and_new_edit_drops_redo():
    from core.mask_edit import MaskHistory

    history = MaskHistory()
    empty, one, two = (np.full((2, 3), v, np.uint8) for v in (0, 1, 0))
    two[0, 0] = 1
    history.push(empty)  # state was `empty`, now `one`
    history.push(one)  # now `two`
    assert not history.can_redo
    assert history.undo(two).tolist() == one.tolist()
    assert history.undo(one).tolist() == empty.tolist()
    assert history.undo(empty) is None
    assert history.can_redo
    assert history.redo(empty).tolist() == one.tolist()
    assert history.redo(one).tolist() == two.tolist()
    assert history.redo(two) is None
    history.undo(two)
    history.push(one)  # a new edit after an undo: the undone future is gone
    assert not history.can_redo


def test_mask_history_keeps_stacks_of_layers():
    from core.mask_edit import MaskHistory

    history = MaskHistory()
    layers = np.zeros((2, 3, 4), np.uint8)
    layers[1, 2, 3] = 1
    history.push(layers)
    assert history.undo(np.zeros_like(layers)).tolist() == layers.tolist()


def test_every_label_ink_over_any_other_classifies_as_the_top_one():
    import itertools

    from core.mask_edit import LABEL_INKS, STROKE_OPACITY, classify_inks

    # Source-over compositing of two 0.6-opacity strokes: colour = 0.714 top + 0.286 bottom.
    alpha = STROKE_OPACITY + (1 - STROKE_OPACITY) * STROKE_OPACITY
    weight_top = STROKE_OPACITY / alpha
    for (_i, bottom), (j, top) in itertools.permutations(enumerate(LABEL_INKS), 2):
        blend = [
            round(weight_top * t + (1 - weight_top) * b)
            for t, b in zip(top.colour, bottom.colour, strict=True)
        ]
        raster = np.array([[[*blend, round(255 * alpha)]]], np.uint8)
        assert classify_inks(raster)[0, 0] == j + 1, (bottom, top)


def test_merge_canvas_layers_rail_and_obstacle_inks():
    from core.mask_edit import (
        OBSTACLE_COLOUR,
        OBSTACLE_ERASE_COLOUR,
        RIGHT_RAIL_COLOUR,
        merge_canvas_layers,
    )

    layers = np.zeros((2, 6, 6), np.uint8)
    layers[0, :, 4:] = 1  # rail in the two right columns
    layers[1, 5, :] = 1  # obstacle in the bottom row
    raster = _raster(6, 6)
    _paint(raster, slice(0, 2), slice(0, 2), ADD_COLOUR)  # rail +4
    _paint(raster, slice(0, 6), slice(5, 6), ERASE_COLOUR)  # rail -6 (column 5)
    _paint(raster, slice(2, 4), slice(2, 4), OBSTACLE_COLOUR)  # obstacle +4
    _paint(raster, slice(5, 6), slice(0, 3), OBSTACLE_ERASE_COLOUR)  # obstacle -3
    _paint(raster, slice(3, 4), slice(0, 1), RIGHT_RAIL_COLOUR)  # a marker: changes nothing
    merged = merge_canvas_layers(layers, raster)
    rail = np.zeros((6, 6), np.uint8)
    rail[:, 4] = 1
    rail[0:2, 0:2] = 1
    obstacle = np.zeros((6, 6), np.uint8)
    obstacle[5, 3:] = 1
    obstacle[2:4, 2:4] = 1
    assert merged[0].tolist() == rail.tolist()
    assert merged[1].tolist() == obstacle.tolist()
    assert layers[0, 0, 0] == 0  # the input is not modified


def test_painted_layers_ignores_markers():
    from core.mask_edit import LEFT_RAIL_COLOUR, OBSTACLE_COLOUR, painted_layers

    raster = _raster(4, 4)
    assert painted_layers(None) == frozenset() and painted_layers(raster) == frozenset()
    _paint(raster, slice(0, 1), slice(0, 1), LEFT_RAIL_COLOUR)
    assert painted_layers(raster) == frozenset()
    _paint(raster, slice(1, 2), slice(0, 1), OBSTACLE_COLOUR)
    assert painted_layers(raster) == frozenset({1})


def test_polygon_subtract_from_points():
    mask = np.ones((6, 8), np.uint8)
    # A rectangle covering pixel centres x 2..5, y 1..3 (skimage fills vertices inclusively).
    cut = fill_polygon(mask, np.array([[2, 1], [5, 1], [5, 3], [2, 3]], float), 0)
    expected = np.ones((6, 8), np.uint8)
    expected[1:4, 2:6] = 0
    assert cut.tolist() == expected.tolist()


def test_fill_between_rails_straight_track():
    from core.mask_edit import fill_between_rails, rails_polygon

    # Clicked out of order; near (bottom) to far (top) after sorting by y.
    left = np.array([[2, 0], [2, 9]], float)
    right = np.array([[6, 9], [6, 4], [6, 0]], float)
    assert rails_polygon(left, right).tolist() == [[2, 9], [2, 0], [6, 0], [6, 4], [6, 9]]
    filled = fill_between_rails(np.zeros((10, 10), np.uint8), left, right)
    expected = np.zeros((10, 10), np.uint8)
    expected[:, 2:7] = 1
    assert filled.tolist() == expected.tolist()
    removed = fill_between_rails(filled, left, right, value=0)
    assert not removed.any()


def test_fill_between_rails_converging_track_is_a_trapezoid():
    from core.mask_edit import fill_between_rails

    left = np.array([[0, 8], [3, 0]], float)  # near left at x 0, far at x 3
    right = np.array([[8, 8], [5, 0]], float)
    filled = fill_between_rails(np.zeros((9, 9), np.uint8), left, right)
    widths = filled.sum(axis=1)
    assert widths[0] == 3 and widths[8] == 9  # far row x 3..5, near row x 0..8
    assert (np.diff(widths) >= 0).all()


def test_fill_between_rails_needs_two_points_per_rail():
    from core.mask_edit import fill_between_rails

    with pytest.raises(ValueError, match="at least 2 points along each rail.*1 on the left"):
        fill_between_rails(
            np.zeros((5, 5), np.uint8), np.array([[1, 1]]), np.array([[3, 1], [3, 4]])
        )
    with pytest.raises(ValueError, match="0 on the right"):
        fill_between_rails(np.zeros((5, 5), np.uint8), np.array([[1, 1], [1, 3]]), np.zeros((0, 2)))


def test_fill_box_exclusive_and_clipped():
    from core.mask_edit import fill_box

    box = fill_box(np.zeros((5, 6), np.uint8), (1, 2, 4, 3))
    assert np.argwhere(box).tolist() == [[2, 1], [2, 2], [2, 3]]
    clipped = fill_box(np.zeros((5, 6), np.uint8), (-3, 3, 99, 99))
    assert clipped[3:].all() and not clipped[:3].any()
    assert not fill_box(clipped, (0, 0, 6, 5), 0).any()


def test_canvas_points_and_mapping_to_image():
    from core.mask_edit import canvas_points, canvas_to_image, parse_css_colour

    # As the canvas's point mode stores a click at (40, 30): origin left/centre, radius 3, stroke 2.
    drawing = {
        "objects": [
            {
                "type": "Circle",
                "left": 36.0,
                "top": 30.0,
                "originX": "left",
                "originY": "center",
                "radius": 3,
                "strokeWidth": 2,
                "fill": "rgba(0, 230, 255, 0.6)",
            },
            {"type": "Path", "path": []},
        ]
    }
    [(x, y, colour)] = canvas_points(drawing)
    assert (x, y, colour) == (40.0, 30.0, (0, 230, 255))
    fit = CanvasFit(scale_x=2.0, scale_y=2.0, offset_x=10.0)
    assert canvas_to_image(np.array([[x, y]]), fit).tolist() == [[15.0, 15.0]]
    assert parse_css_colour("#ff8000") == (255, 128, 0) and parse_css_colour("blue") is None
    assert canvas_points(None) == []
