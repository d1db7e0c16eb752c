"""Turn strokes drawn on the app's canvas into rail-mask edits, and keep an undo history.

The drawing component (streamlit-drawable-canvas) has no eraser, so the app paints with two colours:
strokes and polygon fills in `ADD_COLOUR` set rail pixels, those in `ERASE_COLOUR` clear them. The
canvas hands back its raster as RGBA at canvas size (often smaller or larger than the image); this
module classifies each painted canvas pixel by colour, maps it onto the image grid through the
canvas's `background_fit` and applies it to the mask. Raster order means the last stroke on top
wins, like a real eraser.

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
    """Committed rail masks, newest last, so an edit can be undone.

    Masks are stored bit-packed (a 1920x1080 mask takes 259 kB, not 2 MB), and at most `max_depth`
    are kept: the oldest is dropped first.

    Attributes:
        max_depth: how many earlier masks to keep.
    """

    max_depth: int = 20
    _packed: list[tuple[tuple[int, int], np.ndarray]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self._packed)

    @property
    def can_undo(self) -> bool:
        return bool(self._packed)

    def push(self, mask: np.ndarray) -> None:
        """Remember `mask` ((H, W) uint8 in {0, 1}) as the state to return to on undo."""
        mask = np.asarray(mask)
        self._packed.append((mask.shape, np.packbits(mask > 0)))
        del self._packed[: max(0, len(self._packed) - self.max_depth)]

    def pop(self) -> np.ndarray | None:
        """Return the most recent remembered mask and forget it; None when there is none."""
        if not self._packed:
            return None
        shape, bits = self._packed.pop()
        count = shape[0] * shape[1]
        return np.unpackbits(bits, count=count).reshape(shape).astype(np.uint8)

    def clear(self) -> None:
        self._packed.clear()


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
