"""LabelDraft: edits as undo steps, redo, dirtiness, saving through the folder's version check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.io.images import read_mask, write_png
from core.label import LabelConflict, LabelDraft, LabelFolder
from core.mask_edit import ADD_COLOUR, ERASE_COLOUR, OBSTACLE_COLOUR, CanvasFit


@pytest.fixture
def folder(tmp_path: Path) -> LabelFolder:
    (tmp_path / "set").mkdir()
    write_png(tmp_path / "set" / "a.png", np.zeros((8, 10, 3), np.uint8))
    return LabelFolder(tmp_path, "set")


def _draft(folder: LabelFolder) -> LabelDraft:
    return LabelDraft.from_loaded(folder.path, folder.load("a"))


def _raster(colour, rows: slice, cols: slice, shape=(8, 10)) -> np.ndarray:
    raster = np.zeros((*shape, 4), np.uint8)
    raster[rows, cols, :3] = colour
    raster[rows, cols, 3] = 153
    return raster


def test_brush_add_then_erase_then_undo_redo(folder):
    draft = _draft(folder)
    assert not draft.is_dirty
    fit = CanvasFit.stretched((10, 8), (8, 10))
    assert draft.apply_canvas(_raster(ADD_COLOUR, slice(None), slice(2, 6)), fit)
    assert draft.rail_mask.sum() == 8 * 4 and draft.is_dirty
    assert draft.apply_canvas(_raster(ERASE_COLOUR, slice(0, 4), slice(None)), fit)
    expected = np.zeros((8, 10), np.uint8)
    expected[4:, 2:6] = 1
    assert draft.rail_mask.tolist() == expected.tolist()
    assert not draft.apply_canvas(None, fit)  # nothing painted: no undo step
    assert draft.undo() and draft.rail_mask.sum() == 32
    assert draft.undo() and not draft.rail_mask.any() and not draft.is_dirty
    assert not draft.undo()
    assert draft.redo() and draft.redo()
    assert draft.rail_mask.tolist() == expected.tolist()
    assert not draft.redo()


def test_obstacle_brush_and_box_edit_the_obstacle_layer_only(folder):
    draft = _draft(folder)
    draft.apply_canvas(_raster(OBSTACLE_COLOUR, slice(1, 3), slice(1, 3)), None)
    assert draft.obstacle_mask.sum() == 4 and not draft.rail_mask.any()
    draft.add_box((5, 5, 8, 7))
    assert draft.obstacle_mask.sum() == 4 + 6
    draft.undo()
    assert draft.obstacle_mask.sum() == 4


def test_fill_between_rails_from_clicked_points(folder):
    draft = _draft(folder)
    draft.add_rail_point("left", (2, 0))
    with pytest.raises(ValueError, match="at least 2 points"):
        draft.fill_between_rails()
    assert draft.left_rail == [(2.0, 0.0)]  # kept for the user to finish
    draft.add_rail_point("left", (2, 7))
    draft.add_rail_point("right", (6, 7))
    draft.add_rail_point("right", (6, 0))
    assert draft.fill_between_rails()
    expected = np.zeros((8, 10), np.uint8)
    expected[:, 2:7] = 1
    assert draft.rail_mask.tolist() == expected.tolist()
    assert draft.left_rail == [] and draft.right_rail == []
    draft.fill_polygon(np.array([[2, 0], [6, 0], [6, 3], [2, 3]]), add=False)
    assert draft.rail_mask.sum() == 5 * 4
    draft.undo()
    assert draft.rail_mask.tolist() == expected.tolist()


def test_commit_refuses_masks_of_another_size(folder):
    draft = _draft(folder)
    with pytest.raises(ValueError, match="does not fit"):
        draft.commit(rail_mask=np.ones((3, 3), np.uint8))
    assert not draft.commit(rail_mask=np.zeros((8, 10), np.uint8))  # no change, no step


def test_save_makes_the_draft_clean_and_tracks_the_version(folder):
    draft = _draft(folder)
    draft.commit(rail_mask=np.ones((8, 10), np.uint8))
    draft.save(folder)
    assert not draft.is_dirty
    assert read_mask(folder.path / "a_mask.png").all()
    draft.commit(rail_mask=np.zeros((8, 10), np.uint8))
    draft.save(folder)  # the second save starts from the first one's version: no conflict
    assert not read_mask(folder.path / "a_mask.png").any()


def test_stale_draft_conflicts_and_can_be_saved_as_a_copy(folder):
    mine, theirs = _draft(folder), _draft(folder)
    theirs.commit(rail_mask=np.ones((8, 10), np.uint8))
    theirs.save(folder)
    mine.commit(obstacle_mask=np.ones((8, 10), np.uint8))
    with pytest.raises(LabelConflict):
        mine.save(folder)
    assert mine.is_dirty  # the edits are still there
    assert mine.save_copy(folder) == "a-copy1"
    assert folder.load("a-copy1").obstacle_mask.all()
    assert folder.load("a").rail_mask.all() and not folder.load("a").obstacle_mask.any()
