"""Pictures of anomaly maps, densities and detections as uint8 RGB arrays, for the CLI and app.

Every function returns a new (H, W, 3) uint8 RGB array and leaves its inputs untouched. Scales are
fixed (a score of 0.5 is the same grey or colour in every image); nothing is min-max stretched per
image, so two pictures can be compared by eye.
"""

from __future__ import annotations

import numpy as np

# Off-rail / uncovered pixels in `anomaly_visual`. Not the seed's neutral 0.5 grey: that is also
# the colour of a score of 0.5, and an unsure network would vanish into the background.
IGNORED_GREY = (92, 100, 122)
REGION_COLOUR = (255, 210, 0)  # region boxes and their centroids
CENTROID_COLOUR = (0, 255, 255)  # the paper's single centroid
TEXT_COLOUR = (255, 255, 255)


def _rgb(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {arr.dtype}")
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def _check_map(values: np.ndarray, shape: tuple[int, int], name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.shape != shape:
        raise ValueError(f"{name} shape {arr.shape} differs from the image shape {shape}")
    return arr


def _to_uint8(values: np.ndarray, vmax: float) -> np.ndarray:
    if not vmax > 0:
        raise ValueError(f"vmax must be > 0, got {vmax}")
    scaled = np.asarray(values, dtype=np.float32) * np.float32(255.0 / vmax)
    np.nan_to_num(scaled, copy=False, nan=0.0)
    return np.clip(scaled + 0.5, 0, 255).astype(np.uint8)


def anomaly_visual(
    anomaly_map: np.ndarray, rail_mask: np.ndarray, coverage: np.ndarray | None = None
) -> np.ndarray:
    """Grey anomaly map: black = railway (s = 0), white = anomaly (s = 1), blue-grey = ignored.

    Args:
        anomaly_map: (H, W) float in [0, 1].
        rail_mask: (H, W) {0, 1}; pixels outside are drawn mid-grey.
        coverage: (H, W) bool, pixels the network scored; uncovered ones are grey too.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    scores = np.asarray(anomaly_map)
    if scores.ndim != 2:
        raise ValueError(f"anomaly_map must be (H, W), got shape {scores.shape}")
    keep = _check_map(rail_mask, scores.shape, "rail_mask") != 0
    if coverage is not None:
        keep &= _check_map(coverage, scores.shape, "coverage").astype(bool)
    grey = _to_uint8(scores, 1.0)
    out = np.repeat(grey[..., None], 3, axis=2)
    out[~keep] = IGNORED_GREY
    return out


def heatmap(values: np.ndarray, vmax: float = 1.0) -> np.ndarray:
    """Inferno colour map of values on the fixed scale [0, vmax] (never per-image min-max).

    Args:
        values: (H, W) float; clipped to [0, vmax].
        vmax: value drawn at the top of the scale.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    import cv2

    arr = np.asarray(values)
    if arr.ndim != 2:
        raise ValueError(f"values must be (H, W), got shape {arr.shape}")
    bgr = cv2.applyColorMap(_to_uint8(arr, vmax), cv2.COLORMAP_INFERNO)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _line_width(shape: tuple[int, ...]) -> int:
    return max(1, round(min(shape[:2]) / 300))


def detection_overlay(image: np.ndarray, localisation, opacity: float = 0.5) -> np.ndarray:
    """The image with the thresholded density ρ_θ tinted on, region boxes, centroids and labels.

    Args:
        image: (H, W, 3) uint8 RGB.
        localisation: a `core.detect.localise.Localisation` of the same size.
        opacity: weight of the tint where ρ > θ, in [0, 1].

    Returns:
        (H, W, 3) uint8 RGB. Region boxes are drawn in yellow with their rank and peak density; the
        paper's single centroid is a cyan cross.
    """
    import cv2

    base = _rgb(image)
    if not 0.0 <= opacity <= 1.0:
        raise ValueError(f"opacity must be in [0, 1], got {opacity}")
    thresholded = _check_map(localisation.thresholded, base.shape[:2], "localisation")
    out = base.copy()
    if localisation.found and localisation.regions:
        # Tint only the boxes around the regions: on a full frame they are a small part of it.
        left = min(r.box[0] for r in localisation.regions)
        top = min(r.box[1] for r in localisation.regions)
        right = max(r.box[2] for r in localisation.regions)
        bottom = max(r.box[3] for r in localisation.regions)
        window = (slice(top, bottom), slice(left, right))
        values = thresholded[window]
        tint = heatmap(values, 1.0)
        blended = cv2.addWeighted(base[window], 1.0 - opacity, tint, opacity, 0.0)
        out[window] = np.where((values > 0)[..., None], blended, out[window])
    width = _line_width(base.shape)
    font_scale = 0.4 * width
    for rank, region in enumerate(localisation.regions, start=1):
        left, top, right, bottom = region.box
        cv2.rectangle(out, (left, top), (right - 1, bottom - 1), REGION_COLOUR, width)
        cv2.drawMarker(
            out, region.centroid_xy, REGION_COLOUR, cv2.MARKER_TILTED_CROSS, 6 * width, width
        )
        label = f"{rank}: {region.peak:.2f}"
        origin = (left, max(top - 3 * width, 10 * width))
        cv2.putText(out, label, origin, cv2.FONT_HERSHEY_SIMPLEX, font_scale, (0, 0, 0), width + 2)
        cv2.putText(out, label, origin, cv2.FONT_HERSHEY_SIMPLEX, font_scale, TEXT_COLOUR, width)
    if localisation.centroid_xy is not None:
        cv2.drawMarker(
            out, localisation.centroid_xy, CENTROID_COLOUR, cv2.MARKER_CROSS, 10 * width, width
        )
    return out


def mask_overlay(
    image: np.ndarray,
    mask: np.ndarray,
    opacity: float = 0.4,
    colour: tuple[int, int, int] = (0, 255, 0),
) -> np.ndarray:
    """The image with `colour` blended in where `mask` is non-zero.

    Args:
        image: (H, W, 3) uint8 RGB.
        mask: (H, W) {0, 1} (any non-zero counts).
        opacity: weight of the colour, in [0, 1].
        colour: RGB.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    import cv2

    base = _rgb(image)
    if not 0.0 <= opacity <= 1.0:
        raise ValueError(f"opacity must be in [0, 1], got {opacity}")
    keep = _check_map(mask, base.shape[:2], "mask") != 0
    fill = np.empty_like(base)
    fill[:] = np.asarray(colour, dtype=np.uint8)
    blended = cv2.addWeighted(base, 1.0 - opacity, fill, opacity, 0.0)
    out = base.copy()
    cv2.copyTo(blended, keep.view(np.uint8), out)
    return out


def box_overlay(
    image: np.ndarray, box: tuple[int, int, int, int], colour: tuple[int, int, int] = (0, 128, 255)
) -> np.ndarray:
    """The image with one (left, top, right, bottom) box (exclusive) drawn, e.g. a ground truth."""
    import cv2

    out = _rgb(image).copy()
    left, top, right, bottom = (int(v) for v in box)
    cv2.rectangle(out, (left, top), (right - 1, bottom - 1), colour, _line_width(out.shape))
    return out
