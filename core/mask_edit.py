"""Turn strokes drawn on the app's canvas into mask edits, and keep an undo/redo history.

The drawing component (streamlit-drawable-canvas) has no eraser, so the app paints with two colours:
strokes and polygon fills in `ADD_COLOUR` set rail pixels, those in `ERASE_COLOUR` clear them. The
canvas hands back its raster as RGBA at canvas size (often smaller or larger than the image); this
module classifies each painted canvas pixel by colour, maps it onto the image grid through the
canvas's `background_fit` and applies it to the mask. Raster order means the last stroke on top
wins, like a real eraser. The Label page paints two masks (rail, obstacle) with more inks
(`LABEL_INKS`, `merge_canvas_layers`) and builds shapes from points (`fill_between_rails`,
`fill_polygon`, `fill_box`).

Conventions: masks are (H, W) uint8 in {0, 1} (the rail mask E of the paper); canvas rasters are
(h, w, 4) uint8 RGBA; x is the column and y the row.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Strokes are drawn semi-transparent so the image stays visible under them; at 0.6 opacity a new
# stroke still outweighs whatever it covers, so the colour classification below follows the top one.
ADD_COLOUR = (0, 220, 0)
ERASE_COLOUR = (230, 0, 200)
STROKE_OPACITY = 0.6
# Anti-aliased stroke edges have partial alpha; below this they are too faint to count as painted.
MIN_PAINT_ALPHA = 48

ADD = 1
ERASE = -1


def css_colour(rgb: tuple[int, int, int], opacity: float = STROKE_OPACITY) -> str:
    """Format an RGB colour as a CSS ``rgba(...)`` string for the canvas's stroke and fill."""
    r, g, b = rgb
    return f"rgba({r}, {g}, {b}, {opacity:g})"


@dataclass(frozen=True, slots=True)
class CanvasFit:
    """Where the image sits on the canvas (the canvas's ``background_fit``).

    Attributes:
        scale_x: canvas px per image px along x.
        scale_y: canvas px per image px along y.
        offset_x: canvas x of the image's left edge, px.
        offset_y: canvas y of the image's top edge, px.
    """

    scale_x: float
    scale_y: float
    offset_x: float = 0.0
    offset_y: float = 0.0

    def __post_init__(self) -> None:
        if not (self.scale_x > 0 and self.scale_y > 0):
            raise ValueError(f"canvas scale must be positive, got {self.scale_x}, {self.scale_y}")

    @classmethod
    def stretched(cls, canvas_size: tuple[int, int], image_shape: tuple[int, int]) -> CanvasFit:
        """The fit of an image stretched over the whole canvas.

        Args:
            canvas_size: (width, height) of the canvas in px.
            image_shape: (H, W) of the image.
        """
        (canvas_w, canvas_h), (h, w) = canvas_size, image_shape
        return cls(scale_x=canvas_w / w, scale_y=canvas_h / h)

    @classmethod
    def from_component(
        cls, fit: dict | None, canvas_size: tuple[int, int], image_shape: tuple[int, int]
    ) -> CanvasFit:
        """Read the component's ``background_fit`` dict, or assume a stretch when it is missing.

        The component measures scale against the background it was given (its ``natural_width``
        and ``natural_height``), which the app shrinks or enlarges from the image first; the
        scale is converted back to canvas px per image px here.

        Args:
            fit: ``{natural_width, natural_height, scale_x, scale_y, offset_x, offset_y}`` as
                returned by the canvas, or None (no background yet, or a headless test).
            canvas_size: (width, height) of the canvas in px.
            image_shape: (H, W) of the image.
        """
        if not fit:
            return cls.stretched(canvas_size, image_shape)
        h, w = image_shape
        natural_w = float(fit.get("natural_width") or w)
        natural_h = float(fit.get("natural_height") or h)
        return cls(
            scale_x=float(fit["scale_x"]) * natural_w / w,
            scale_y=float(fit["scale_y"]) * natural_h / h,
            offset_x=float(fit.get("offset_x", 0.0)),
            offset_y=float(fit.get("offset_y", 0.0)),
        )


def canvas_size(
    image_shape: tuple[int, int], max_width: int = 720, min_width: int = 448
) -> tuple[int, int]:
    """Choose the canvas size for an image: its aspect ratio, between `min_width` and `max_width`.

    Small crops are enlarged (a 224 px crop is hard to paint at 1:1) and large frames shrunk.

    Args:
        image_shape: (H, W) of the image.
        max_width: widest canvas, px.
        min_width: narrowest canvas, px.

    Returns:
        (width, height) in px.
    """
    h, w = image_shape
    if h <= 0 or w <= 0:
        raise ValueError(f"image shape must be positive, got {image_shape}")
    width = int(min(max(w, min_width), max_width))
    return width, max(1, round(h * width / w))


def classify_strokes(rgba: np.ndarray) -> np.ndarray:
    """Label each canvas pixel as an add stroke, an erase stroke or untouched.

    A pixel counts as painted when its alpha is at least `MIN_PAINT_ALPHA`; it is an erase when it
    is closer to `ERASE_COLOUR` than to `ADD_COLOUR` in RGB.

    Args:
        rgba: (h, w, 4) uint8 canvas raster (alpha 0 where nothing was drawn).

    Returns:
        (h, w) int8: `ADD` (1), `ERASE` (-1) or 0.

    Raises:
        ValueError: `rgba` is not an (h, w, 4) array.
    """
    rgba = np.asarray(rgba)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"canvas data must be (h, w, 4) RGBA, got shape {rgba.shape}")
    rgb = rgba[..., :3].astype(np.int32)
    to_add = ((rgb - np.array(ADD_COLOUR)) ** 2).sum(axis=2)
    to_erase = ((rgb - np.array(ERASE_COLOUR)) ** 2).sum(axis=2)
    painted = rgba[..., 3] >= MIN_PAINT_ALPHA
    labels = np.zeros(rgba.shape[:2], dtype=np.int8)
    labels[painted & (to_add <= to_erase)] = ADD
    labels[painted & (to_add > to_erase)] = ERASE
    return labels


def labels_on_image(labels: np.ndarray, fit: CanvasFit, image_shape: tuple[int, int]) -> np.ndarray:
    """Resample canvas stroke labels onto the image grid (nearest neighbour).

    Each image pixel takes the label of the canvas pixel under its centre; image pixels that fall
    outside the canvas are untouched.

    Args:
        labels: (h, w) int8 from `classify_strokes`.
        fit: where the image lies on the canvas.
        image_shape: (H, W) of the image.

    Returns:
        (H, W) int8 in {-1, 0, 1}.
    """
    h, w = image_shape
    canvas_h, canvas_w = labels.shape
    cols = np.floor(fit.offset_x + (np.arange(w) + 0.5) * fit.scale_x).astype(np.int64)  # (W,)
    rows = np.floor(fit.offset_y + (np.arange(h) + 0.5) * fit.scale_y).astype(np.int64)  # (H,)
    col_ok = (cols >= 0) & (cols < canvas_w)
    row_ok = (rows >= 0) & (rows < canvas_h)
    sampled = labels[np.clip(rows, 0, canvas_h - 1)[:, None], np.clip(cols, 0, canvas_w - 1)]
    return np.where(row_ok[:, None] & col_ok[None, :], sampled, 0).astype(np.int8)  # (H, W)


def apply_labels(mask: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Set mask pixels under add strokes to 1 and under erase strokes to 0.

    Args:
        mask: (H, W) uint8 in {0, 1}.
        labels: (H, W) int8 in {-1, 0, 1}, the same shape.

    Returns:
        A new (H, W) uint8 mask in {0, 1}; `mask` is not modified.
    """
    if mask.shape != labels.shape:
        raise ValueError(f"mask {mask.shape} and stroke labels {labels.shape} differ in shape")
    edited = (np.asarray(mask) > 0).astype(np.uint8)
    edited[labels == ADD] = 1
    edited[labels == ERASE] = 0
    return edited


def merge_canvas(
    mask: np.ndarray, rgba: np.ndarray | None, fit: CanvasFit | None = None
) -> np.ndarray:
    """Apply everything painted on the canvas to `mask`.

    Args:
        mask: (H, W) uint8 in {0, 1}, the committed mask the canvas was drawn over.
        rgba: (h, w, 4) uint8 canvas raster, or None (nothing drawn yet).
        fit: the image's placement on the canvas; None means stretched over the whole canvas.

    Returns:
        (H, W) uint8 in {0, 1}: a new array (a copy of `mask` when nothing was painted).
    """
    if rgba is None:
        return (np.asarray(mask) > 0).astype(np.uint8)
    labels = classify_strokes(rgba)
    if fit is None:
        fit = CanvasFit.stretched((labels.shape[1], labels.shape[0]), mask.shape)
    return apply_labels(mask, labels_on_image(labels, fit, mask.shape))


def fill_polygon(mask: np.ndarray, points_xy: np.ndarray, value: int) -> np.ndarray:
    """Fill a polygon given in image px with `value` (1 adds rail, 0 removes it).

    For polygons built outside the canvas (e.g. from a JSON drawing); canvas polygons already arrive
    filled in the raster and go through `merge_canvas`.

    Args:
        mask: (H, W) uint8 in {0, 1}.
        points_xy: (N, 2) float vertices (x, y) in image px, N >= 3.
        value: 1 or 0.

    Returns:
        A new (H, W) uint8 mask.
    """
    from skimage.draw import polygon

    points_xy = np.asarray(points_xy, dtype=np.float64)
    if points_xy.ndim != 2 or points_xy.shape[0] < 3 or points_xy.shape[1] != 2:
        raise ValueError(f"a polygon needs (N >= 3, 2) vertices, got shape {points_xy.shape}")
    if value not in (0, 1):
        raise ValueError(f"fill value must be 0 or 1, got {value}")
    rows, cols = polygon(points_xy[:, 1], points_xy[:, 0], shape=mask.shape)
    edited = (np.asarray(mask) > 0).astype(np.uint8)
    edited[rows, cols] = value
    return edited


@dataclass(slots=True)
class MaskHistory:
    """Committed masks, newest last, so an edit can be undone, and undone edits redone.

    Masks are stored bit-packed (a 1920x1080 mask takes 259 kB, not 2 MB), and at most `max_depth`
    are kept on each stack: the oldest is dropped first. Any shape of 0/1 array works, e.g. the
    Label page keeps its rail and obstacle masks together as one (2, H, W) stack.

    `push` + `pop` is the plain undo stack (`pop` forgets the state); `undo(current)` and
    `redo(current)` move between the two stacks, and a new `push` (a new edit) drops the redo
    stack, as in every editor.

    Attributes:
        max_depth: how many earlier (and later) masks to keep.
    """

    max_depth: int = 20
    _packed: list[tuple[tuple[int, ...], np.ndarray]] = field(default_factory=list)
    _redo: list[tuple[tuple[int, ...], np.ndarray]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self._packed)

    @property
    def can_undo(self) -> bool:
        return bool(self._packed)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    @staticmethod
    def _pack(mask: np.ndarray) -> tuple[tuple[int, ...], np.ndarray]:
        mask = np.asarray(mask)
        return mask.shape, np.packbits(mask > 0)

    @staticmethod
    def _unpack(entry: tuple[tuple[int, ...], np.ndarray]) -> np.ndarray:
        shape, bits = entry
        count = int(np.prod(shape))
        return np.unpackbits(bits, count=count).reshape(shape).astype(np.uint8)

    def _trim(self, stack: list) -> None:
        del stack[: max(0, len(stack) - self.max_depth)]

    def push(self, mask: np.ndarray) -> None:
        """Remember `mask` (uint8 in {0, 1}) as the state to return to on undo; clears redo."""
        self._packed.append(self._pack(mask))
        self._trim(self._packed)
        self._redo.clear()

    def pop(self) -> np.ndarray | None:
        """Return the most recent remembered mask and forget it; None when there is none."""
        if not self._packed:
            return None
        return self._unpack(self._packed.pop())

    def undo(self, current: np.ndarray) -> np.ndarray | None:
        """Step back: return the previous mask and keep `current` for `redo`; None if none."""
        if not self._packed:
            return None
        self._redo.append(self._pack(current))
        self._trim(self._redo)
        return self._unpack(self._packed.pop())

    def redo(self, current: np.ndarray) -> np.ndarray | None:
        """Step forward again after `undo`, keeping `current` for undo; None if nothing to redo."""
        if not self._redo:
            return None
        self._packed.append(self._pack(current))
        self._trim(self._packed)
        return self._unpack(self._redo.pop())

    def clear(self) -> None:
        self._packed.clear()
        self._redo.clear()


def resize_for_canvas(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an image to the canvas `size` (width, height) for use as its background.

    Args:
        image: (H, W, 3) uint8.
        size: (width, height) in px, e.g. from `canvas_size`.

    Returns:
        (height, width, 3) uint8; area averaging when shrinking, bilinear when enlarging.
    """
    from PIL import Image

    width, height = size
    if image.shape[1] == width and image.shape[0] == height:
        return image
    shrinking = width < image.shape[1]
    method = Image.Resampling.BOX if shrinking else Image.Resampling.BILINEAR
    return np.asarray(Image.fromarray(image).resize((width, height), method), dtype=np.uint8)


# ---------------------------------------------------------------------------------------------
# Label page: several inks on one canvas, shapes from points, canvas objects

# Obstacle inks and rail markers beside the rail brush's two colours. Chosen so that a 0.6-opacity
# stroke of any ink over any other still classifies as the top ink (tests check every pair), and
# apart from the mask tints the app paints under the canvas.
OBSTACLE_COLOUR = (255, 120, 0)
OBSTACLE_ERASE_COLOUR = (0, 0, 0)
LEFT_RAIL_COLOUR = (255, 255, 255)
RIGHT_RAIL_COLOUR = (0, 230, 255)

RAIL_LAYER = 0
OBSTACLE_LAYER = 1
MARKER = -1  # an ink that marks points and edits no mask


@dataclass(frozen=True, slots=True)
class Ink:
    """A canvas colour and what painting with it does.

    Attributes:
        colour: RGB of the ink.
        layer: index of the mask it edits (`RAIL_LAYER`, `OBSTACLE_LAYER`), or `MARKER`.
        value: 1 sets pixels of that mask, 0 clears them.
    """

    colour: tuple[int, int, int]
    layer: int
    value: int


LABEL_INKS = (
    Ink(ADD_COLOUR, RAIL_LAYER, 1),
    Ink(ERASE_COLOUR, RAIL_LAYER, 0),
    Ink(OBSTACLE_COLOUR, OBSTACLE_LAYER, 1),
    Ink(OBSTACLE_ERASE_COLOUR, OBSTACLE_LAYER, 0),
    Ink(LEFT_RAIL_COLOUR, MARKER, 0),
    Ink(RIGHT_RAIL_COLOUR, MARKER, 0),
)


def classify_inks(rgba: np.ndarray, inks: tuple[Ink, ...] = LABEL_INKS) -> np.ndarray:
    """Label each canvas pixel with the nearest ink (in RGB) of `inks`.

    Like `classify_strokes`, a pixel counts as painted when its alpha is at least
    `MIN_PAINT_ALPHA`.

    Args:
        rgba: (h, w, 4) uint8 canvas raster.
        inks: the inks in use.

    Returns:
        (h, w) int8: 0 where unpainted, else 1 + the index of the ink in `inks`.
    """
    rgba = np.asarray(rgba)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"canvas data must be (h, w, 4) RGBA, got shape {rgba.shape}")
    rgb = rgba[..., :3].astype(np.int32)
    palette = np.array([ink.colour for ink in inks], dtype=np.int32)  # (K, 3)
    distance = ((rgb[:, :, None, :] - palette[None, None]) ** 2).sum(axis=3)  # (h, w, K)
    nearest = distance.argmin(axis=2).astype(np.int8) + 1
    return np.where(rgba[..., 3] >= MIN_PAINT_ALPHA, nearest, 0).astype(np.int8)


def merge_canvas_layers(
    layers: np.ndarray,
    rgba: np.ndarray | None,
    fit: CanvasFit | None = None,
    inks: tuple[Ink, ...] = LABEL_INKS,
) -> np.ndarray:
    """Apply everything painted on the canvas to a stack of masks, each ink to its own layer.

    Args:
        layers: (L, H, W) uint8 in {0, 1}, e.g. (rail mask, obstacle mask).
        rgba: (h, w, 4) uint8 canvas raster, or None (nothing drawn).
        fit: the image's placement on the canvas; None means stretched over the whole canvas.
        inks: the inks in use; `MARKER` inks change nothing.

    Returns:
        A new (L, H, W) uint8 stack in {0, 1}.
    """
    layers = (np.asarray(layers) > 0).astype(np.uint8)
    if layers.ndim != 3:
        raise ValueError(f"layers must be (L, H, W), got shape {layers.shape}")
    if rgba is None:
        return layers
    labels = classify_inks(rgba, inks)
    shape = layers.shape[1:]
    if fit is None:
        fit = CanvasFit.stretched((labels.shape[1], labels.shape[0]), shape)
    on_image = labels_on_image(labels, fit, shape)
    for index, ink in enumerate(inks, start=1):
        if ink.layer == MARKER:
            continue
        if not 0 <= ink.layer < layers.shape[0]:
            raise ValueError(f"ink {ink.colour} edits layer {ink.layer}; there are {len(layers)}")
        layers[ink.layer][on_image == index] = ink.value
    return layers


def painted_layers(rgba: np.ndarray | None, inks: tuple[Ink, ...] = LABEL_INKS) -> frozenset[int]:
    """The layers the canvas raster would edit (markers excluded); empty when nothing is painted."""
    if rgba is None:
        return frozenset()
    present = np.unique(classify_inks(rgba, inks))
    return frozenset(inks[i - 1].layer for i in present if i > 0 and inks[i - 1].layer != MARKER)


def rails_polygon(left_xy: np.ndarray, right_xy: np.ndarray) -> np.ndarray:
    """The polygon between two rails clicked as points: left near -> far, then right far -> near.

    Points are sorted by y: near is the bottom of the image (large y). Each rail needs at least two
    points; the order in which they were clicked does not matter.

    Args:
        left_xy: (N, 2) points (x, y) along the left rail, image px.
        right_xy: (M, 2) points along the right rail.

    Returns:
        (N + M, 2) float64 polygon vertices (x, y).

    Raises:
        ValueError: fewer than two points on a rail.
    """
    left = np.asarray(left_xy, dtype=np.float64).reshape(-1, 2)
    right = np.asarray(right_xy, dtype=np.float64).reshape(-1, 2)
    if len(left) < 2 or len(right) < 2:
        raise ValueError(
            "fill between rails needs at least 2 points along each rail (near and far), got "
            f"{len(left)} on the left rail and {len(right)} on the right rail"
        )
    left_near_to_far = left[np.argsort(-left[:, 1], kind="stable")]
    right_far_to_near = right[np.argsort(right[:, 1], kind="stable")]
    return np.concatenate([left_near_to_far, right_far_to_near])


def fill_between_rails(
    mask: np.ndarray, left_xy: np.ndarray, right_xy: np.ndarray, value: int = 1
) -> np.ndarray:
    """Fill the track between two clicked rails (the seed's rail mask: rails + area between).

    Args:
        mask: (H, W) uint8 in {0, 1}.
        left_xy: (N >= 2, 2) points (x, y) along the left rail, image px, any order.
        right_xy: (M >= 2, 2) points along the right rail.
        value: 1 adds the track, 0 removes it.

    Returns:
        A new (H, W) uint8 mask.

    Raises:
        ValueError: fewer than two points on a rail.
    """
    return fill_polygon(mask, rails_polygon(left_xy, right_xy), value)


def fill_box(
    mask: np.ndarray, box: tuple[float, float, float, float], value: int = 1
) -> np.ndarray:
    """Fill a box (left, top, right, bottom), right/bottom exclusive, image px; clipped to the mask.

    Fractional edges round to the nearest pixel edge.

    Returns:
        A new (H, W) uint8 mask.
    """
    if value not in (0, 1):
        raise ValueError(f"fill value must be 0 or 1, got {value}")
    h, w = np.asarray(mask).shape[:2]
    left, top, right, bottom = (round(float(v)) for v in box)
    left, right = max(0, min(left, right)), min(w, max(left, right))
    top, bottom = max(0, min(top, bottom)), min(h, max(top, bottom))
    edited = (np.asarray(mask) > 0).astype(np.uint8)
    edited[top:bottom, left:right] = value
    return edited


def canvas_to_image(points_xy: np.ndarray, fit: CanvasFit) -> np.ndarray:
    """Map canvas px (x, y) to image px through the canvas fit. Returns (N, 2) float64."""
    points = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    return np.stack(
        [(points[:, 0] - fit.offset_x) / fit.scale_x, (points[:, 1] - fit.offset_y) / fit.scale_y],
        axis=1,
    )


def parse_css_colour(text: str) -> tuple[int, int, int] | None:
    """RGB of a CSS ``rgb(...)`` / ``rgba(...)`` / ``#rrggbb`` colour; None if not one of those."""
    text = str(text).strip().lower()
    if text.startswith("#") and len(text) == 7:
        try:
            return tuple(int(text[i : i + 2], 16) for i in (1, 3, 5))  # type: ignore[return-value]
        except ValueError:
            return None
    if text.startswith(("rgb(", "rgba(")) and text.endswith(")"):
        parts = text[text.index("(") + 1 : -1].split(",")
        try:
            return tuple(int(round(float(p))) for p in parts[:3])  # type: ignore[return-value]
        except ValueError:
            return None
    return None


_ORIGIN = {"left": 0.0, "top": 0.0, "center": 0.5, "right": 1.0, "bottom": 1.0}


def canvas_points(json_data: dict | None) -> list[tuple[float, float, tuple[int, int, int] | None]]:
    """The points placed in the canvas's ``point`` mode: (x, y, RGB of the fill), canvas px.

    The component draws each point as a Fabric circle; its centre is recovered from the circle's
    origin, radius, scale and stroke (``left``/``top`` refer to the origin corner).
    """
    points = []
    for obj in (json_data or {}).get("objects", []):
        if str(obj.get("type", "")).lower() != "circle":
            continue
        radius = float(obj.get("radius", 0.0))
        stroke = float(obj.get("strokeWidth", 0.0) or 0.0)
        width = 2 * radius * float(obj.get("scaleX", 1.0)) + stroke
        height = 2 * radius * float(obj.get("scaleY", 1.0)) + stroke
        origin_x = _ORIGIN.get(obj.get("originX", "left"), 0.0)
        origin_y = _ORIGIN.get(obj.get("originY", "top"), 0.0)
        x = float(obj.get("left", 0.0)) + (0.5 - origin_x) * width
        y = float(obj.get("top", 0.0)) + (0.5 - origin_y) * height
        points.append((x, y, parse_css_colour(obj.get("fill") or obj.get("stroke") or "")))
    return points
