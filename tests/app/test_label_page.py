"""The Label page headless (AppTest): tools, undo/redo, saving, navigation, conflicts.

The drawing canvas does not render in AppTest; what a browser would send is injected through
session state under the canvas's key (a raster as a PNG data URL and the Fabric JSON), as the
Detect page's mask-editor tests do. Images are 224 x 168, so the canvas is 448 x 336: canvas
(x, y) covers image pixel (x // 2, y // 2).
"""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest
from stubs import png_bytes

from core.io.images import read_mask, write_png
from core.label import LabelFolder
from core.mask_edit import (
    ADD_COLOUR,
    ERASE_COLOUR,
    LEFT_RAIL_COLOUR,
    OBSTACLE_COLOUR,
    RIGHT_RAIL_COLOUR,
    css_colour,
)

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 60
SHAPE = (168, 224)
CANVAS = (336, 448)


@pytest.fixture
def label_root(app_env: Path) -> Path:
    """Folder `set` under the data root: a (unlabelled), b (rail mask), c (rail + obstacle)."""
    folder = app_env / "set"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in "abc":
        write_png(folder / f"{name}.png", rng.integers(0, 255, (*SHAPE, 3), dtype=np.uint8))
    band = np.zeros(SHAPE, np.uint8)
    band[:, 80:140] = 1
    write_png(folder / "b_mask.png", band)
    (folder / "b.txt").write_text("0 0 0 0 0\n")
    write_png(folder / "c_mask.png", band)
    obstacle = np.zeros(SHAPE, np.uint8)
    obstacle[100:120, 100:110] = 1
    write_png(folder / "c_obstacle.png", obstacle)
    (folder / "c.txt").write_text("1 100 100 110 120\n")
    return app_env


def _page(folder: str | None = "set") -> AppTest:
    at = AppTest.from_file(str(ROOT / "pages" / "label.py"), default_timeout=TIMEOUT_S)
    if folder is not None:
        # As if typed into the picker (AppTest's set_value only takes listed options, and a
        # typed path outside them can only be injected before the first run).
        at.session_state["label_folder"] = folder
    return at.run()


def _clean(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]


def _draft(at: AppTest):
    return at.session_state["_label_draft"]


def _raster(paint: list[tuple[slice, slice, tuple[int, int, int]]]) -> np.ndarray:
    raster = np.zeros((*CANVAS, 4), np.uint8)
    for rows, cols, colour in paint:
        raster[rows, cols, :3] = colour
        raster[rows, cols, 3] = 153
    return raster


def _send(at: AppTest, raster: np.ndarray | None = None, objects: list | None = None) -> AppTest:
    """What the canvas sends after a stroke (raster) or a click in point mode (objects)."""
    data = None
    if raster is not None:
        data = "data:image/png;base64," + base64.b64encode(png_bytes(raster)).decode("ascii")
    key = f"label_canvas_{at.session_state['_label_canvas_revision']}"
    at.session_state[key] = {
        "drawing": {"raw": {"objects": objects or []}, "data": data},
        "backgroundFit": None,
    }
    return at.run()


def _point(x: float, y: float, colour: tuple[int, int, int]) -> dict:
    # As the canvas's point mode stores a click at (x, y): a circle, origin left / centre.
    return {
        "type": "Circle",
        "left": x - 5,
        "top": y,
        "originX": "left",
        "originY": "center",
        "radius": 4,
        "strokeWidth": 2,
        "fill": css_colour(colour),
        "stroke": css_colour(colour),
    }


def _images(at: AppTest):
    """The image picker (its key changes with the listing, so find it by its label)."""
    return next(s for s in at.selectbox if s.label == "Image")


def _tool(at: AppTest, tool: str) -> AppTest:
    at.radio(key="label_tool").set_value(tool)
    return at.run()


def test_page_is_registered_and_lists_images_with_status(label_root):
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=120).run()
    at.switch_page("pages/label.py").run()
    _clean(at)
    assert at.title[0].value == "Label rail masks and obstacles"
    picker = at.selectbox(key="label_folder")
    assert picker.options == ["set"]
    picker.set_value("set").run()
    _clean(at)
    images = _images(at)
    assert images.value == "a"  # the first image without a mask
    assert images.options == [
        "○ a: no mask",
        "◐ b: rail mask",
        "● c: rail mask + obstacles",
    ]
    assert "2 of 3 images labelled" in at.get("progress")[0].proto.text
    labels = {b.label for b in at.get("download_button")}
    assert labels == {"Download zip (images, masks, txt)", "Download COCO JSON (RLE masks)"}


@pytest.mark.parametrize("path", ["../..", "/etc", "set/../../.."])
def test_folders_outside_the_data_root_are_refused(label_root, path):
    at = _page(path)
    assert not at.exception
    assert any("outside the data root" in e.value for e in at.error), [e.value for e in at.error]


def test_a_symlink_out_of_the_data_root_is_refused(label_root, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    write_png(outside / "x.png", np.zeros((8, 8, 3), np.uint8))
    (label_root / "escape").symlink_to(outside, target_is_directory=True)
    assert "escape" not in _page(None).selectbox(key="label_folder").options
    at = _page("escape")
    assert any("outside the data root" in e.value for e in at.error)


def test_brush_add_erase_undo_redo(label_root):
    at = _page()
    _clean(at)
    revision = at.session_state["_label_canvas_revision"]
    # An add stroke over canvas columns 100..199 = image columns 50..99.
    at = _send(at, _raster([(slice(None), slice(100, 200), ADD_COLOUR)]))
    _clean(at)
    band = np.zeros(SHAPE, np.uint8)
    band[:, 50:100] = 1
    assert _draft(at).rail_mask.tolist() == band.tolist()
    assert at.session_state["_label_canvas_revision"] == revision + 1  # applied: a fresh canvas
    # An erase stroke over canvas rows 0..99 = image rows 0..49.
    _tool(at, "Rail brush: erase")
    at = _send(at, _raster([(slice(0, 100), slice(None), ERASE_COLOUR)]))
    erased = band.copy()
    erased[:50] = 0
    assert _draft(at).rail_mask.tolist() == erased.tolist()
    assert any("Unsaved changes" in c.value for c in at.caption)
    at.button(key="label_undo").click().run()
    assert _draft(at).rail_mask.tolist() == band.tolist()
    at.button(key="label_undo").click().run()
    assert not _draft(at).rail_mask.any()
    assert at.button(key="label_undo").disabled
    at.button(key="label_redo").click().run()
    at.button(key="label_redo").click().run()
    _clean(at)
    assert _draft(at).rail_mask.tolist() == erased.tolist()
    assert at.button(key="label_redo").disabled
    assert not (label_root / "set" / "a_mask.png").exists()  # nothing saved yet


def test_polygon_subtract(label_root):
    at = _page()
    _images(at).set_value("b").run()
    before = _draft(at).rail_mask.copy()
    _tool(at, "Rail polygon: subtract")
    # A closed polygon arrives filled in the raster: canvas x 160-239, y 0-99 = image 80-119, 0-49
    at = _send(at, _raster([(slice(0, 100), slice(160, 240), ERASE_COLOUR)]))
    _clean(at)
    expected = before.copy()
    expected[:50, 80:120] = 0
    assert _draft(at).rail_mask.tolist() == expected.tolist()


def test_fill_between_rails_from_clicked_points(label_root):
    at = _page()
    _tool(at, "Left rail: click points")
    at = _send(at, objects=[_point(40, 330, LEFT_RAIL_COLOUR)])
    at.button(key="label_fill_rails").click().run()
    assert any("at least 2 points along each rail" in e.value for e in at.error)
    at = _send(at, objects=[_point(40, 10, LEFT_RAIL_COLOUR)])
    _tool(at, "Right rail: click points")
    at = _send(
        at, objects=[_point(120, 10, RIGHT_RAIL_COLOUR), _point(120, 330, RIGHT_RAIL_COLOUR)]
    )
    assert _draft(at).left_rail == [(20.0, 165.0), (20.0, 5.0)]
    assert _draft(at).right_rail == [(60.0, 5.0), (60.0, 165.0)]
    assert any("2 on the left rail, 2 on the right rail" in c.value for c in at.caption)
    at.button(key="label_fill_rails").click().run()
    _clean(at)
    mask = _draft(at).rail_mask
    expected = np.zeros(SHAPE, np.uint8)
    expected[5:166, 20:61] = 1  # the rectangle between x = 20 and 60, y = 5 and 165
    assert mask.tolist() == expected.tolist()
    assert _draft(at).left_rail == []  # used up


def test_obstacle_box_and_save_write_the_folder_format(label_root):
    at = _page()
    at = _send(at, _raster([(slice(None), slice(100, 200), ADD_COLOUR)]))
    _tool(at, "Obstacle box")
    # A rect drawn in rect mode, filled with the obstacle ink: image box (60, 40) - (80, 60).
    at = _send(at, _raster([(slice(80, 120), slice(120, 160), OBSTACLE_COLOUR)]))
    at.button(key="label_save").click().run()
    _clean(at)
    folder = label_root / "set"
    assert read_mask(folder / "a_mask.png")[:, 50:100].all()
    assert read_mask(folder / "a_obstacle.png").sum() == 20 * 20
    assert (folder / "a.txt").read_text() == "1 60 40 80 60\n"
    assert any("Saved a" in s.value for s in at.success)
    assert any("Saved." in c.value for c in at.caption)
    assert "● a: rail mask + obstacles" in _images(at).options


def test_next_and_previous_save_first(label_root):
    at = _page()
    at = _send(at, _raster([(slice(None), slice(0, 40), ADD_COLOUR)]))
    at.button(key="label_next").click().run()
    _clean(at)
    assert read_mask(label_root / "set" / "a_mask.png")[:, :20].all()
    assert _images(at).value == "b"
    assert _draft(at).name == "b"
    assert at.button(key="label_next").disabled is False
    _tool(at, "Rail brush: erase")
    at = _send(at, _raster([(slice(None), slice(None), ERASE_COLOUR)]))
    at.button(key="label_previous").click().run()
    assert not read_mask(label_root / "set" / "b_mask.png").any()  # b's edit was saved
    assert _draft(at).name == "a" and _draft(at).rail_mask[:, :20].all()  # a, back from disk
    assert at.button(key="label_previous").disabled


def test_picking_another_image_saves_first(label_root):
    at = _page()
    at = _send(at, _raster([(slice(None), slice(0, 40), ADD_COLOUR)]))
    _images(at).set_value("c").run()
    _clean(at)
    assert read_mask(label_root / "set" / "a_mask.png")[:, :20].all()
    assert _draft(at).name == "c" and _draft(at).obstacle_mask.sum() == 200


def test_someone_else_saved_first_gives_the_conflict_and_a_copy(label_root):
    at = _page()
    at = _send(at, _raster([(slice(None), slice(0, 40), ADD_COLOUR)]))
    # Another annotator saves image a meanwhile.
    other = LabelFolder(label_root, "set")
    theirs = np.zeros(SHAPE, np.uint8)
    theirs[:, 200:] = 1
    other.save("a", theirs, np.zeros(SHAPE, np.uint8), other.load("a").version)
    at.button(key="label_save").click().run()
    assert not at.exception
    [message] = [e.value for e in at.error]
    assert message.startswith("a: a_mask.png, a_obstacle.png, a.txt changed on disk")
    assert "Reload" in message and "copy" in message
    assert read_mask(label_root / "set" / "a_mask.png").tolist() == theirs.tolist()
    # Navigating away must not lose or overwrite anything either.
    at.button(key="label_next").click().run()
    assert _draft(at).name == "a" and at.error
    at.button(key="label_save_copy").click().run()
    _clean(at)
    copy = LabelFolder(label_root, "set").load("a-copy1")
    assert copy.rail_mask[:, :20].all() and not copy.rail_mask[:, 20:].any()
    assert _draft(at).rail_mask.tolist() == theirs.tolist()  # reloaded: their version
    assert any("a-copy1" in s.value for s in at.success)


def test_conflict_reload_drops_my_edits(label_root):
    at = _page()
    at = _send(at, _raster([(slice(None), slice(0, 40), ADD_COLOUR)]))
    other = LabelFolder(label_root, "set")
    other.save("a", np.ones(SHAPE, np.uint8), np.zeros(SHAPE, np.uint8), other.load("a").version)
    at.button(key="label_save").click().run()
    at.button(key="label_reload").click().run()
    _clean(at)
    assert _draft(at).rail_mask.all() and not _draft(at).is_dirty


def test_prelabel_from_the_proposer_and_from_the_reprojected_mask(label_root, monkeypatch):
    from stubs import fake_propose_rail_mask

    import core.detect.railmask
    from ui import state

    monkeypatch.setattr(core.detect.railmask, "propose_rail_mask", fake_propose_rail_mask)
    at = _page()
    at.button(key="label_prelabel").click().run()
    _clean(at)
    proposal = fake_propose_rail_mask(np.zeros((*SHAPE, 3), np.uint8))
    assert _draft(at).rail_mask.tolist() == proposal.tolist()
    assert at.button(key="label_prelabel_reprojected").disabled  # nothing handed over yet
    wrong_size = np.ones((10, 10), np.uint8)
    at.session_state[state.REPROJECTED_FOR_LABEL] = state.Reprojected("x.png", "k", wrong_size)
    at.run()
    assert at.button(key="label_prelabel_reprojected").disabled
    reprojected = np.zeros(SHAPE, np.uint8)
    reprojected[10:20] = 1
    at.session_state[state.REPROJECTED_FOR_LABEL] = state.Reprojected("a.png", "k", reprojected)
    at.run()
    at.button(key="label_prelabel_reprojected").click().run()
    _clean(at)
    assert _draft(at).rail_mask.tolist() == reprojected.tolist()
    at.button(key="label_undo").click().run()
    assert _draft(at).rail_mask.tolist() == proposal.tolist()


def test_overlay_toggle_and_opacity_keep_the_edits(label_root):
    at = _page()
    at = _send(at, _raster([(slice(None), slice(0, 40), ADD_COLOUR)]))
    button = at.button(key="label_toggle_overlay")
    assert button.label == "Hide masks"
    button.click().run()
    assert at.button(key="label_toggle_overlay").label == "Show masks"
    at.slider(key="label_opacity").set_value(0.8).run()
    _clean(at)
    assert _draft(at).rail_mask[:, :20].all()
