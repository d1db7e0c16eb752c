"""Density, threshold and centroid: anomaly map -> detected obstacles (paper §III-C, seed §7.5).

The anomaly map s(x, y) in [0, 1] is first restricted to the rail mask E, then smoothed with a
K_d x K_d mean filter (the *density* ρ, zero padding: off-image pixels count as score 0). An image
has a detection when max ρ > θ (strict, as the seed). The paper's single obstacle position is the
centroid of ρ over the pixels where ρ > θ, weighted by ρ itself. On top of that we report the
connected regions of (ρ > θ), so a frame with two obstacles shows two boxes.

Precision: ρ is float32. OpenCV's box filter sums float32 input in float64 and rounds once, so ρ
is the correctly rounded mean (checked against scipy in the tests). θ is compared in float32 too,
the precision of the map, so a window whose mean equals θ in the map's own precision is *not* a
detection, exactly as the seed's float32 torch comparison behaves.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# θ grid of the seed evaluation (§7.5): 0.05, 0.10, ..., 0.95; rounded so 0.15 is exactly 0.15.
THRESHOLDS: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(1, 20))
# K_d grid swept by `core evaluate`; the seed tuned K_d by hand over similar values (§7.6).
DENSITY_KERNELS: tuple[int, ...] = (7, 11, 15, 21, 29, 35, 51)
# A mean of ρ-weighted integer coordinates that is an integer in exact arithmetic may land one ulp
# below it after float64 division; floor() must not turn 3.0 - 4e-16 into 2.
_CENTROID_EPS = 1e-9


@dataclass(frozen=True, slots=True)
class Region:
    """One connected region of (ρ > θ), 8-connected.

    Attributes:
        centroid_xy: (x, y) px, floor of the ρ-weighted mean over the region (x = column).
        box: (left, top, right, bottom) px, right/bottom exclusive.
        area_px: number of pixels in the region.
        peak: max ρ inside the region, in (θ, 1].
    """

    centroid_xy: tuple[int, int]
    box: tuple[int, int, int, int]
    area_px: int
    peak: float

    def to_json(self) -> dict:
        return {
            "centroid_xy": list(self.centroid_xy),
            "box": list(self.box),
            "area_px": self.area_px,
            "peak": self.peak,
        }


@dataclass(frozen=True, slots=True)
class Localisation:
    """Result of `localise` for one image.

    Attributes:
        density: (H, W) float32 ρ in [0, 1], the K_d x K_d mean of the masked anomaly map.
        thresholded: (H, W) float32, ρ where ρ > θ, else 0 (seed ρ_θ).
        found: max ρ > θ.
        centroid_xy: (x, y) px, the ρ_θ-weighted centroid over the whole image (all regions
            merged, as the paper), or None when nothing was found.
        regions: connected regions of (ρ > θ), highest peak first.
        max_density: max ρ (0 for an empty rail mask).
        density_kernel: K_d used, odd, px.
        threshold: θ used.
    """

    density: np.ndarray = field(repr=False)
    thresholded: np.ndarray = field(repr=False)
    found: bool
    centroid_xy: tuple[int, int] | None
    regions: tuple[Region, ...]
    max_density: float
    density_kernel: int
    threshold: float

    def to_json(self) -> dict:
        """Everything but the arrays, JSON-ready."""
        return {
            "found": self.found,
            "centroid_xy": None if self.centroid_xy is None else list(self.centroid_xy),
            "max_density": self.max_density,
            "density_kernel": self.density_kernel,
            "threshold": self.threshold,
            "regions": [r.to_json() for r in self.regions],
        }


def check_kernel(density_kernel: int) -> int:
    """Validate K_d: a positive odd integer (the window must have a centre pixel)."""
    if isinstance(density_kernel, bool) or int(density_kernel) != density_kernel:
        raise ValueError(f"density_kernel must be an odd integer >= 1, got {density_kernel!r}")
    k = int(density_kernel)
    if k < 1 or k % 2 == 0:
        raise ValueError(f"density_kernel must be an odd integer >= 1, got {density_kernel}")
    return k


def check_threshold(threshold: float) -> float:
    """Validate θ: a finite number in [0, 1)."""
    t = float(threshold)
    if not math.isfinite(t) or not 0.0 <= t < 1.0:
        raise ValueError(f"threshold θ must be in [0, 1), got {threshold!r}")
    return t


def _masked_scores(anomaly_map: np.ndarray, rail_mask: np.ndarray | None) -> np.ndarray:
    """Return s_E = s * E as C-contiguous float32, validating shapes and range."""
    import cv2

    scores = np.asarray(anomaly_map)
    if scores.ndim != 2:
        raise ValueError(f"anomaly_map must be (H, W), got shape {scores.shape}")
    scores = np.ascontiguousarray(scores, dtype=np.float32)
    if scores.size:
        lo, hi = float(scores.min()), float(scores.max())
        if not (0.0 <= lo and hi <= 1.0):  # the negated form also catches NaN
            raise ValueError(f"anomaly_map values must be in [0, 1], found range [{lo}, {hi}]")
    if rail_mask is None:
        return scores
    mask = np.asarray(rail_mask)
    if mask.shape != scores.shape:
        raise ValueError(
            f"rail_mask shape {mask.shape} differs from anomaly_map shape {scores.shape}"
        )
    if scores.size == 0:
        return scores
    # copyTo leaves zeros where the mask is 0; ~2x faster than a float multiply on a full frame.
    return cv2.copyTo(scores, np.ascontiguousarray(mask != 0, dtype=np.uint8))


def density_map(
    anomaly_map: np.ndarray, rail_mask: np.ndarray | None, density_kernel: int
) -> np.ndarray:
    """K_d x K_d mean of the masked anomaly map, zero padding (paper ρ).

    Args:
        anomaly_map: (H, W) float in [0, 1], 1 = anomalous.
        rail_mask: (H, W) {0, 1} (any non-zero counts as rail), or None for "everywhere".
        density_kernel: K_d, odd, px.

    Returns:
        (H, W) float32 ρ in [0, 1].

    Raises:
        ValueError: bad shapes, values outside [0, 1] or NaN, K_d not a positive odd integer.
    """
    import cv2

    k = check_kernel(density_kernel)
    masked = _masked_scores(anomaly_map, rail_mask)
    if masked.size == 0:
        return masked.copy()
    # BORDER_CONSTANT + normalize divides every window by K², so off-image pixels count as 0.
    density = cv2.boxFilter(
        masked, cv2.CV_32F, (k, k), normalize=True, borderType=cv2.BORDER_CONSTANT
    )
    # Rounding can push a mean of values in [0, 1] a hair outside; keep the documented range.
    np.clip(density, 0.0, 1.0, out=density)
    return density


def _check_density(density: np.ndarray) -> np.ndarray:
    """ρ as C-contiguous float32 (H, W); the comparisons with θ are made in float32."""
    arr = np.asarray(density)
    if arr.ndim != 2:
        raise ValueError(f"density must be (H, W), got shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float32)


def _floor_mean(weighted_sum: float, total: float) -> int:
    return int(math.floor(weighted_sum / total + _CENTROID_EPS))


def _above(density: np.ndarray, theta: float) -> np.ndarray:
    """ρ_θ: ρ where ρ > θ (strict, float32 comparison, as `d > np.float32(θ)`), else 0."""
    import cv2

    return cv2.threshold(density, theta, 0.0, cv2.THRESH_TOZERO)[1]


def _centroid(weights: np.ndarray) -> tuple[int, int]:
    """Floor of the weighted mean (x, y) of a float32 weight map with a positive sum.

    Sums run in float64 (exact for the few thousand float32 terms of a crop). Not cv2.moments:
    it reads a 2-column or 1-row array as a contour, not an image.
    """
    column_sums = np.add.reduce(weights, axis=0, dtype=np.float64)
    row_sums = np.add.reduce(weights, axis=1, dtype=np.float64)
    total = float(column_sums.sum())
    x_sum = float(column_sums @ np.arange(weights.shape[1], dtype=np.float64))
    y_sum = float(row_sums @ np.arange(weights.shape[0], dtype=np.float64))
    return _floor_mean(x_sum, total), _floor_mean(y_sum, total)


def localise(
    anomaly_map: np.ndarray,
    rail_mask: np.ndarray | None,
    density_kernel: int,
    threshold: float,
) -> Localisation:
    """Detect obstacles in one anomaly map: density ρ (K_d), threshold θ, centroid, regions.

    Args:
        anomaly_map: (H, W) float in [0, 1] (s, 1 = "not railway").
        rail_mask: (H, W) {0, 1}, the evaluation mask E; off-rail pixels count as 0.
            None = every pixel is rail.
        density_kernel: K_d, odd side of the mean filter in px.
        threshold: θ in [0, 1); found = max ρ > θ, strictly.

    Returns:
        Localisation with ρ, ρ_θ, the paper's single centroid and the connected regions.

    Raises:
        ValueError: shapes differ, values outside [0, 1] or NaN, K_d not odd, θ outside [0, 1).
    """
    kernel = check_kernel(density_kernel)
    return localise_density(density_map(anomaly_map, rail_mask, kernel), kernel, threshold)


def localise_density(density: np.ndarray, density_kernel: int, threshold: float) -> Localisation:
    """`localise` from a density ρ computed elsewhere: threshold θ, centroid, regions.

    A full frame's ρ is assembled from its crops at the crops' own scale
    (`core.detect.tiling.crop_density`), so the frame is judged as the crops the (K_d, θ) were
    chosen on; this is the step both share.

    Args:
        density: (H, W) float32 ρ in [0, 1].
        density_kernel: K_d that made ρ (odd px), recorded in the result.
        threshold: θ in [0, 1); found = max ρ > θ, strictly.

    Returns:
        Localisation.
    """
    import cv2

    theta = check_threshold(threshold)
    kernel = check_kernel(density_kernel)
    density = _check_density(density)
    max_density = float(density.max()) if density.size else 0.0
    if not max_density > np.float32(theta):
        return Localisation(
            density, np.zeros_like(density), False, None, (), max_density, kernel, theta
        )
    thresholded = _above(density, theta)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(
        (thresholded > 0).view(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    regions = []
    for i in range(1, count):  # label 0 is the background
        left, top, width, height, area = (int(v) for v in stats[i])
        box = (left, top, left + width, top + height)
        if count == 2:  # one region: it is the whole of ρ_θ, skip the per-region copy
            regions.append(Region(_centroid(thresholded), box, area, max_density))
            break
        window = (slice(top, top + height), slice(left, left + width))
        weights = cv2.copyTo(thresholded[window], (labels[window] == i).view(np.uint8))
        _, peak, _, _ = cv2.minMaxLoc(weights)
        local_x, local_y = _centroid(weights)
        centroid = (left + local_x, top + local_y)
        regions.append(Region(centroid, box, area, float(np.float32(peak))))
    regions.sort(key=lambda r: (-r.peak, r.centroid_xy[1], r.centroid_xy[0]))
    centroid_xy = regions[0].centroid_xy if count == 2 else _centroid(thresholded)
    return Localisation(
        density,
        thresholded,
        True,
        centroid_xy,
        tuple(regions),
        max_density,
        kernel,
        theta,
    )


@dataclass(frozen=True, slots=True)
class ThresholdSweep:
    """The paper's detection for one image at one K_d and many θ at once.

    Attributes:
        density_kernel: K_d, px.
        thresholds: (T,) θ values, as given.
        max_density: max ρ of the image.
        found: (T,) bool, max ρ > θ.
        centroid_xy: (T, 2) int64 (x, y) per θ; (-1, -1) where nothing was found.
    """

    density_kernel: int
    thresholds: tuple[float, ...]
    max_density: float
    found: np.ndarray
    centroid_xy: np.ndarray


def sweep_thresholds(
    anomaly_map: np.ndarray,
    rail_mask: np.ndarray | None,
    density_kernel: int,
    thresholds: Sequence[float] = THRESHOLDS,
) -> ThresholdSweep:
    """`localise`'s found flag and centroid for every θ, computing ρ once.

    Per θ this costs one threshold and two float64 reductions (about 2 ms on a 1920x1080
    frame, a few µs on a 224 crop), and gives exactly `localise`'s answer (a test checks it).

    Args:
        anomaly_map: (H, W) float in [0, 1].
        rail_mask: (H, W) {0, 1} or None.
        density_kernel: K_d, odd, px.
        thresholds: θ values in [0, 1), any order.

    Returns:
        ThresholdSweep.
    """
    kernel = check_kernel(density_kernel)
    return sweep_density(density_map(anomaly_map, rail_mask, kernel), kernel, thresholds)


def sweep_density(
    density: np.ndarray, density_kernel: int, thresholds: Sequence[float] = THRESHOLDS
) -> ThresholdSweep:
    """`sweep_thresholds` from a density ρ computed elsewhere (see `localise_density`)."""
    thetas = tuple(check_threshold(t) for t in thresholds)
    if not thetas:
        raise ValueError("thresholds must not be empty")
    kernel = check_kernel(density_kernel)
    density = _check_density(density)
    max_density = float(density.max()) if density.size else 0.0
    found = np.asarray([max_density > np.float32(t) for t in thetas], dtype=bool)
    centroids = np.full((len(thetas), 2), -1, dtype=np.int64)
    for i in np.flatnonzero(found):
        centroids[i] = _centroid(_above(density, thetas[i]))
    return ThresholdSweep(kernel, thetas, max_density, found, centroids)
