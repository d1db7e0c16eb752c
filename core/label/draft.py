"""The labels of one image while they are being edited: two masks, rail points, undo and redo.

A `LabelDraft` is what the Label page keeps in the session between reruns. Every edit (canvas
strokes, a polygon, fill between rails, a pre-label, a box) is one undo step; saving goes through
`LabelFolder.save` with the draft's base version, so a conflicting save is refused, not merged.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from core import mask_edit
from core.label.store import LabelFolder, LoadedSample, SampleVersion

Side = Literal["left", "right"]


def _digest(layers: np.ndarray) -> str:
    return hashlib.sha256(np.packbits(layers > 0).tobytes()).hexdigest()


@dataclass(slots=True)
class LabelDraft:
    """One image's rail and obstacle masks under edit.

    Attributes:
        folder: the labelled folder (its resolved path).
        name: the image.
        layers: (2, H, W) uint8 {0, 1}: `mask_edit.RAIL_LAYER` and `mask_edit.OBSTACLE_LAYER`.
        version: the on-disk version the edits start from (the load's, then each save's).
        left_rail: points (x, y) clicked along the left rail, image px.
        right_rail: points along the right rail.
        history: earlier (and undone) layer stacks.
    """

    folder: Path
    name: str
    layers: np.ndarray
    version: SampleVersion
    left_rail: list[tuple[float, float]] = field(default_factory=list)
    right_rail: list[tuple[float, float]] = field(default_factory=list)
    history: mask_edit.MaskHistory = field(default_factory=mask_edit.MaskHistory)
    _saved_digest: str = ""

    @classmethod
    def from_loaded(cls, folder: Path, sample: LoadedSample) -> LabelDraft:
        layers = np.stack([sample.rail_mask, sample.obstacle_mask]).astype(np.uint8)
        draft = cls(Path(folder), sample.name, layers, sample.version)
        draft._saved_digest = _digest(layers)
        return draft

    @property
    def rail_mask(self) -> np.ndarray:
        return self.layers[mask_edit.RAIL_LAYER]

    @property
    def obstacle_mask(self) -> np.ndarray:
        return self.layers[mask_edit.OBSTACLE_LAYER]

    @property
    def shape(self) -> tuple[int, int]:
        return self.layers.shape[1], self.layers.shape[2]

    @property
    def is_dirty(self) -> bool:
        """True when the masks differ from what was loaded or last saved."""
        return _digest(self.layers) != self._saved_digest

    # -----------------------------------------------------------------------------------------
    # Edits (each one undoable)

    def commit(
        self, rail_mask: np.ndarray | None = None, obstacle_mask: np.ndarray | None = None
    ) -> bool:
        """Replace one or both masks, remembering the current ones for undo.

        Returns:
            True when something changed (an edit that changes nothing is not an undo step).
        """
        new = self.layers.copy()
        edits = ((mask_edit.RAIL_LAYER, rail_mask), (mask_edit.OBSTACLE_LAYER, obstacle_mask))
        for layer, mask in edits:
            if mask is None:
                continue
            mask = np.asarray(mask)
            if mask.shape != self.shape:
                raise ValueError(
                    f"{self.name}: a mask of {mask.shape[1]}x{mask.shape[0]} does not fit the "
                    f"{self.shape[1]}x{self.shape[0]} image"
                )
            new[layer] = mask > 0
        return self._set(new)

    def _set(self, new: np.ndarray) -> bool:
        if np.array_equal(new, self.layers):
            return False
        self.history.push(self.layers)
        self.layers = new.astype(np.uint8)
        return True

    def apply_canvas(self, rgba: np.ndarray | None, fit: mask_edit.CanvasFit | None) -> bool:
        """Apply a canvas raster painted with `mask_edit.LABEL_INKS`. True when a mask changed."""
        return self._set(mask_edit.merge_canvas_layers(self.layers, rgba, fit))

    def fill_polygon(self, points_xy: np.ndarray, *, add: bool, layer: int = 0) -> bool:
        """Add (or subtract) a polygon given in image px to the rail (or obstacle) mask."""
        new = self.layers.copy()
        new[layer] = mask_edit.fill_polygon(new[layer], points_xy, 1 if add else 0)
        return self._set(new)

    def add_box(self, box: tuple[float, float, float, float], *, add: bool = True) -> bool:
        """Mark an obstacle box (left, top, right, bottom; exclusive) in the obstacle mask."""
        new = self.layers.copy()
        layer = mask_edit.OBSTACLE_LAYER
        new[layer] = mask_edit.fill_box(new[layer], box, 1 if add else 0)
        return self._set(new)

    def add_rail_point(self, side: Side, xy: tuple[float, float]) -> None:
        """Remember a point clicked on the left or right rail (not an undo step)."""
        points = self.left_rail if side == "left" else self.right_rail
        points.append((float(xy[0]), float(xy[1])))

    def clear_rail_points(self) -> None:
        self.left_rail.clear()
        self.right_rail.clear()

    def fill_between_rails(self, *, add: bool = True) -> bool:
        """Fill the track between the clicked rail points, then forget the points.

        Raises:
            ValueError: fewer than two points on a rail (the points are kept).
        """
        new = self.layers.copy()
        layer = mask_edit.RAIL_LAYER
        new[layer] = mask_edit.fill_between_rails(
            new[layer], np.array(self.left_rail), np.array(self.right_rail), 1 if add else 0
        )
        self.clear_rail_points()
        return self._set(new)

    def undo(self) -> bool:
        previous = self.history.undo(self.layers)
        if previous is None:
            return False
        self.layers = previous
        return True

    def redo(self) -> bool:
        following = self.history.redo(self.layers)
        if following is None:
            return False
        self.layers = following
        return True

    # -----------------------------------------------------------------------------------------
    # Saving

    def save(self, folder: LabelFolder) -> SampleVersion:
        """Save through `folder` with the draft's base version; the draft is clean afterwards.

        Raises:
            LabelConflict: someone else saved this image since it was loaded; nothing written.
        """
        self.version = folder.save(self.name, self.rail_mask, self.obstacle_mask, self.version)
        self._saved_digest = _digest(self.layers)
        return self.version

    def save_copy(self, folder: LabelFolder) -> str:
        """Save the edits as a new image NAME-copyN (after a conflict). Returns the new name."""
        return folder.save_copy(self.name, self.rail_mask, self.obstacle_mask)
