"""Numerics behind the app's teaching views: what the network sees, and the pipeline step by step.

The local detector classifies each pixel from the K_p x K_p patch around it (K_p, the receptive
field, is 13-51 px). These helpers cut that patch out at a clicked pixel, draw it as a square, lay
several maps side by side on one image, and build the panels of the localisation pipeline
(anomaly map s -> density rho -> thresholded density rho_theta -> centroid), as in the paper's
Figure 3. Images are (H, W, 3) uint8 RGB; x is the column and y the row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from core.detect.localise import Localisation

# One colour per receptive field, so the squares on the image match the captions of the zooms.
RECEPTIVE_FIELD_COLOURS: dict[int, tuple[int, int, int]] = {
    13: (255, 64, 64),
    21: (255, 200, 0),
    29: (0, 200, 255),
    35: (180, 90, 255),
    51: (0, 230, 120),
}
_FALLBACK_COLOUR = (255, 255, 255)
# Outside the image the network sees zero padding after normalisation, which is mid-grey.
_PADDING_GREY = 128


def colour_for(receptive_field: int) -> tuple[int, int, int]:
    """The display colour of a receptive field K_p (white for sizes without a colour)."""
    return RECEPTIVE_FIELD_COLOURS.get(int(receptive_field), _FALLBACK_COLOUR)


def click_to_pixel(click: dict[str, Any], image_shape: tuple[int, int]) -> tuple[int, int]:
    """Convert a click on a displayed (possibly scaled) image to image px.

    Args:
        click: ``{"x", "y", "width", "height"}`` in displayed px, as streamlit-image-coordinates
            returns it.
        image_shape: (H, W) of the full-resolution image.

    Returns:
        (x, y) in image px, clipped into the image.
    """
    h, w = image_shape
    shown_w = float(click.get("width") or w)
    shown_h = float(click.get("height") or h)
    x = int(float(click["x"]) * w / shown_w)
    y = int(float(click["y"]) * h / shown_h)
    return min(max(x, 0), w - 1), min(max(y, 0), h - 1)


def patch_box(xy: tuple[int, int], receptive_field: int) -> tuple[int, int, int, int]:
    """The K_p x K_p square centred on pixel `xy`.

    Args:
        xy: (x, y) pixel.
        receptive_field: K_p in px (odd, so the pixel sits in the middle).

    Returns:
        (left, top, right, bottom) with right/bottom exclusive; may reach outside the image.
    """
    if receptive_field < 1:
        raise ValueError(f"receptive field must be >= 1 px, got {receptive_field}")
    half = receptive_field // 2
    x, y = xy
    return x - half, y - half, x - half + receptive_field, y - half + receptive_field


def extract_patch(image: np.ndarray, xy: tuple[int, int], receptive_field: int) -> np.ndarray:
    """Cut out the K_p x K_p patch the network sees at `xy`, grey where it leaves the image.

    Args:
        image: (H, W, 3) uint8.
        xy: (x, y) pixel.
        receptive_field: K_p in px.

    Returns:
        (K_p, K_p, 3) uint8.
    """
    h, w = image.shape[:2]
    left, top, right, bottom = patch_box(xy, receptive_field)
    patch = np.full((receptive_field, receptive_field, 3), _PADDING_GREY, dtype=np.uint8)
    src_l, src_t, src_r, src_b = max(left, 0), max(top, 0), min(right, w), min(bottom, h)
    if src_r > src_l and src_b > src_t:
        patch[src_t - top : src_b - top, src_l - left : src_r - left] = image[
            src_t:src_b, src_l:src_r
        ]
    return patch


def enlarge(image: np.ndarray, factor: int) -> np.ndarray:
    """Scale a small image up by an integer `factor` with nearest neighbour (pixels stay crisp).

    Args:
        image: (h, w, 3) uint8.
        factor: >= 1.

    Returns:
        (h * factor, w * factor, 3) uint8.
    """
    if factor < 1:
        raise ValueError(f"zoom factor must be >= 1, got {factor}")
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def draw_square(
    image: np.ndarray,
    box: tuple[int, int, int, int],
    colour: tuple[int, int, int],
    thickness: int = 2,
) -> np.ndarray:
    """Draw the outline of `box` (l, t, r, b exclusive) on a copy of `image`, clipped to it."""
    out = image.copy()
    h, w = out.shape[:2]
    left, top, right, bottom = box
    for x0, y0, x1, y1 in (
        (left, top, right, top + thickness),
        (left, bottom - thickness, right, bottom),
        (left, top, left + thickness, bottom),
        (right - thickness, top, right, bottom),
    ):
        x0, x1 = max(x0, 0), min(x1, w)
        y0, y1 = max(y0, 0), min(y1, h)
        if x1 > x0 and y1 > y0:
            out[y0:y1, x0:x1] = colour
    return out


def draw_receptive_fields(
    image: np.ndarray, xy: tuple[int, int], receptive_fields: Sequence[int]
) -> np.ndarray:
    """Draw the K_p x K_p square of every receptive field around `xy`, largest first.

    Lines are 1 px on crops and thicker on large frames so they stay visible when shown shrunk.

    Returns:
        (H, W, 3) uint8 copy of `image`.
    """
    thickness = max(1, round(max(image.shape[:2]) / 400))
    out = image
    for receptive_field in sorted(receptive_fields, reverse=True):
        box = patch_box(xy, receptive_field)
        out = draw_square(out, box, colour_for(receptive_field), thickness)
    if out is image:
        out = image.copy()
    return out


def _caption_strip(text: str, width: int, height: int = 24) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    strip = Image.new("RGB", (width, height), (255, 255, 255))
    font = ImageFont.load_default(size=16)  # Pillow's bundled font: no system fonts needed
    ImageDraw.Draw(strip).text((4, 3), text, fill=(0, 0, 0), font=font)
    return np.asarray(strip, dtype=np.uint8)


def side_by_side(
    tiles: Sequence[np.ndarray], captions: Sequence[str] | None = None, gap_px: int = 6
) -> np.ndarray:
    """Lay images side by side on one white image, each with a caption above, tops aligned.

    Args:
        tiles: (H_i, W_i, 3) uint8 images; shorter ones are padded with white below.
        captions: one short text per tile, or None.
        gap_px: white space between tiles.

    Returns:
        (max H_i + caption height, sum(W_i) + gaps, 3) uint8.
    """
    if not tiles:
        raise ValueError("side_by_side needs at least one image")
    if captions is not None and len(captions) != len(tiles):
        raise ValueError(f"{len(captions)} captions for {len(tiles)} tiles")
    height = max(tile.shape[0] for tile in tiles)
    columns = []
    for index, tile in enumerate(tiles):
        column = np.full((height, tile.shape[1], 3), 255, dtype=np.uint8)
        column[: tile.shape[0]] = tile
        if captions is not None:
            strip = _caption_strip(captions[index], tile.shape[1])
            column = np.concatenate([strip, column], axis=0)
        columns.append(column)
        if index < len(tiles) - 1:
            columns.append(np.full((column.shape[0], gap_px, 3), 255, dtype=np.uint8))
    return np.concatenate(columns, axis=1)


def patch_sheet(
    image: np.ndarray, xy: tuple[int, int], receptive_fields: Sequence[int], width_px: int = 240
) -> np.ndarray:
    """The K_p x K_p patches at `xy`, all enlarged by one factor and framed in their colours.

    One factor for all, so a 51 px patch shows four times as wide as a 13 px one: the sheet
    compares how much of the scene each network sees.

    Args:
        image: (H, W, 3) uint8.
        xy: (x, y) pixel.
        receptive_fields: the K_p values, px.
        width_px: width of the largest patch after enlarging.

    Returns:
        (h, w, 3) uint8, patches side by side with "K_p = ..." captions.
    """
    if not receptive_fields:
        raise ValueError("patch_sheet needs at least one receptive field")
    factor = max(1, width_px // max(receptive_fields))
    patches = []
    for receptive_field in receptive_fields:
        patch = enlarge(extract_patch(image, xy, receptive_field), factor)
        frame = (0, 0, patch.shape[1], patch.shape[0])
        patches.append(draw_square(patch, frame, colour_for(receptive_field), 3))
    return side_by_side(patches, [f"K_p = {k} px" for k in receptive_fields], gap_px=10)


def shrink_to_width(image: np.ndarray, max_width: int) -> np.ndarray:
    """Shrink an image for display to at most `max_width` px wide (area averaging); never enlarge.

    Args:
        image: (H, W, 3) or (H, W) uint8.
        max_width: the widest result in px.

    Returns:
        uint8 array of width min(W, max_width), aspect ratio kept.
    """
    from PIL import Image

    h, w = image.shape[:2]
    if w <= max_width:
        return image
    new_size = (max_width, max(1, round(h * max_width / w)))
    return np.asarray(Image.fromarray(image).resize(new_size, Image.Resampling.BOX), np.uint8)


@dataclass(frozen=True, slots=True)
class PipelineStep:
    """One panel of the localisation pipeline.

    Attributes:
        title: short name ("Anomaly map s").
        explanation: one sentence on what the panel shows.
        image: (H, W, 3) uint8.
    """

    title: str
    explanation: str
    image: np.ndarray


def pipeline_steps(
    image: np.ndarray,
    anomaly_map: np.ndarray,
    rail_mask: np.ndarray,
    localisation: Localisation,
    *,
    density_kernel: int,
    threshold: float,
    coverage: np.ndarray | None = None,
    opacity: float = 0.5,
) -> list[PipelineStep]:
    """Build the paper's Figure 3 panels: input, s, rho, rho_theta and the detection.

    Args:
        image: (H, W, 3) uint8 input.
        anomaly_map: (H, W) float32 s(x, y) in [0, 1], 1 = "not railway".
        rail_mask: (H, W) uint8 {0, 1}, the rail mask E.
        localisation: the result of `core.detect.localise.localise` on these maps.
        density_kernel: K in px, for the captions.
        threshold: theta, for the captions.
        coverage: (H, W) bool, pixels the detector scored (None: all).
        opacity: tint strength of the detection overlay in [0, 1].

    Returns:
        Five panels, in pipeline order.
    """
    from core import viz

    verdict = (
        f"found {len(localisation.regions)} region(s)"
        if localisation.found
        else f"nothing found: peak density {localisation.max_density:.2f} is not above theta"
    )
    return [
        PipelineStep("Input", "The camera image.", image),
        PipelineStep(
            "Anomaly map s",
            "Rail pixels the network calls 'not railway' are white; black is railway; grey lies "
            "outside the rail mask and is ignored.",
            viz.anomaly_visual(anomaly_map, rail_mask, coverage),
        ),
        PipelineStep(
            f"Density rho (K = {density_kernel})",
            f"Mean of s inside the rail mask over a {density_kernel}x{density_kernel} box: "
            "isolated stray pixels fade, compact blobs stay bright. On a full frame it is "
            "taken in each crop at the crop's scale and the highest crop is kept.",
            viz.heatmap(localisation.density),
        ),
        PipelineStep(
            f"Thresholded rho_theta (theta = {threshold:.2f})",
            "Density at or below theta is set to zero; what remains is the obstacle evidence.",
            viz.heatmap(localisation.thresholded),
        ),
        PipelineStep(
            "Detection",
            f"Centroid and box of each region above theta: {verdict}.",
            viz.detection_overlay(image, localisation, opacity=opacity),
        ),
    ]
