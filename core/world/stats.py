"""Per-crop image statistics, and how the world's spread of them compares with real footage.

Seven numbers describe one crop, each over the pixels of its rail mask (the crop as uint8 RGB):

* ``lum``: median grey level (``cv2.COLOR_RGB2GRAY``), 0..255.
* ``iqr``: 75th minus 25th percentile of that grey level (contrast on the track), 0..255.
* ``chrom_r``, ``chrom_b``: median of R / (R + G + B) and of B / (R + G + B); 1/3 is neutral.
* ``sat``: median of the S channel of ``cv2.COLOR_RGB2HSV``, 0..255.
* ``sharp``: log10 of the variance of the 3x3 Laplacian of the grey image (float64).
* ``rail_frac``: fraction of the crop's pixels inside the rail mask, 0..1.

`folder_quantiles` gives their 5/25/50/75/95 % quantiles over the obstacle-free crops of a
folder-format set; `compare_ranges` says, per statistic, whether the world's 5-95 % range contains
the real one (`REAL_FOOTAGE_QUANTILES`). ``python -m core data stats --data DIR`` prints both.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

STATISTICS = ("lum", "iqr", "chrom_r", "chrom_b", "sat", "sharp", "rail_frac")
QUANTILES = (5, 25, 50, 75, 95)  # percent
# A perfectly flat crop has a Laplacian variance of 0; its log is clamped here instead of -inf.
SHARP_FLOOR = -6.0

# Quantiles (QUANTILES order) of the statistics above on real railway footage. Measured outside
# this repository, on 245 obstacle-free 224 px ROI crops (the seed's crop rule, folder format) cut
# from 72 real front-camera frames; the frames' licence forbids sharing them, so only these
# figures live here. They are the target the world's sampling must cover, not values to copy.
REAL_FOOTAGE_QUANTILES: dict[str, tuple[float, ...]] = {
    "lum": (28.0, 54.0, 78.0, 115.0, 148.0),
    "iqr": (10.0, 18.0, 27.0, 43.0, 70.0),
    "chrom_r": (0.289, 0.318, 0.338, 0.359, 0.428),
    "chrom_b": (0.256, 0.307, 0.328, 0.348, 0.384),
    "sat": (12.0, 23.0, 37.0, 58.0, 108.0),
    "sharp": (1.03, 1.78, 2.39, 2.91, 3.29),
    "rail_frac": (0.16, 0.30, 0.35, 0.39, 0.52),
}


def crop_statistics(image: np.ndarray, rail_mask: np.ndarray) -> dict[str, float]:
    """The seven statistics of one crop (see the module docstring).

    Args:
        image: (H, W, 3) uint8 RGB.
        rail_mask: (H, W), non-zero = rail (0/1 or 0/255).

    Returns:
        {name: value} for every name in STATISTICS. A pixel with R + G + B = 0 has no
        chromaticity and counts as neutral (1/3); a flat crop's ``sharp`` is SHARP_FLOOR.

    Raises:
        ValueError: wrong shapes or dtype, or an empty rail mask.
    """
    import cv2

    image = np.asarray(image)
    mask = np.asarray(rail_mask)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    if mask.shape != image.shape[:2]:
        raise ValueError(f"rail mask shape {mask.shape} differs from the image {image.shape[:2]}")
    inside = mask > 0
    if not inside.any():
        raise ValueError("rail mask is empty: the statistics are taken over rail pixels")
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    grey_rail = grey[inside].astype(np.float64)
    p25, p50, p75 = np.percentile(grey_rail, (25, 50, 75))
    rgb = image[inside].astype(np.float64)  # (N, 3)
    total = rgb.sum(axis=1)
    safe = np.where(total > 0, total, 1.0)
    chrom_r = np.where(total > 0, rgb[:, 0] / safe, 1.0 / 3.0)
    chrom_b = np.where(total > 0, rgb[:, 2] / safe, 1.0 / 3.0)
    saturation = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 1][inside]
    # The Laplacian sees the whole crop (its 3x3 support reaches past the mask edge), the
    # variance only the rail pixels.
    laplacian = cv2.Laplacian(grey.astype(np.float64), cv2.CV_64F)
    variance = float(laplacian[inside].var())
    sharp = float(np.log10(variance)) if variance > 10.0**SHARP_FLOOR else SHARP_FLOOR
    return {
        "lum": float(p50),
        "iqr": float(p75 - p25),
        "chrom_r": float(np.median(chrom_r)),
        "chrom_b": float(np.median(chrom_b)),
        "sat": float(np.median(saturation)),
        "sharp": sharp,
        "rail_frac": float(inside.mean()),
    }


@dataclass(frozen=True, slots=True)
class SetQuantiles:
    """Quantiles of the crop statistics over a set.

    Attributes:
        quantiles: {statistic: values at QUANTILES percent}, every name in STATISTICS.
        n: obstacle-free crops measured.
        skipped: obstacle-free crops without rail pixels (left out).
    """

    quantiles: dict[str, tuple[float, ...]]
    n: int
    skipped: int = 0


def quantiles_of(rows: list[dict[str, float]]) -> dict[str, tuple[float, ...]]:
    """{statistic: QUANTILES-percent quantiles} of per-crop statistics (linear interpolation)."""
    if not rows:
        raise ValueError("no crops to take quantiles over")
    return {
        name: tuple(float(q) for q in np.percentile([r[name] for r in rows], QUANTILES))
        for name in STATISTICS
    }


def folder_quantiles(root: str | Path) -> SetQuantiles:
    """Statistics quantiles over the obstacle-free crops (flag 0) of a folder-format set.

    For a FishyRails set written by `core.data.synth.write_fishy` these are the clean twins
    (``c*``); crops with an obstacle are left out because the obstacle is not the world's track.

    Raises:
        ImageError: not a folder-format set.
        ValueError: no obstacle-free crop with rail pixels.
    """
    from core.data.folder import FolderDataset

    rows: list[dict[str, float]] = []
    skipped = 0
    for sample in FolderDataset(root):
        if sample.has_obstacle:
            continue
        if not np.any(sample.rail_mask):
            skipped += 1
            continue
        rows.append(crop_statistics(sample.image, sample.rail_mask))
    if not rows:
        raise ValueError(f"{root}: no obstacle-free crop with rail pixels")
    return SetQuantiles(quantiles_of(rows), len(rows), skipped)


@dataclass(frozen=True, slots=True)
class RangeComparison:
    """One statistic's 5-95 % range, world vs real.

    Attributes:
        statistic: a name in STATISTICS.
        world: (low, high) = the world's (first, last) quantile.
        real: (low, high) of the real crops.
        contains: world low <= real low and world high >= real high.
    """

    statistic: str
    world: tuple[float, float]
    real: tuple[float, float]
    contains: bool


def compare_ranges(
    world: dict[str, tuple[float, ...]],
    real: dict[str, tuple[float, ...]] = REAL_FOOTAGE_QUANTILES,
) -> tuple[RangeComparison, ...]:
    """Per statistic (STATISTICS order), does the world's outer-quantile range hold the real one?

    Args:
        world: {statistic: quantiles}, low to high (e.g. `SetQuantiles.quantiles`); the first
            and last values are the range (5 % and 95 % for QUANTILES).
        real: the same for the reference footage.
    """
    missing = [name for name in STATISTICS if name not in world or name not in real]
    if missing:
        raise ValueError(f"quantiles missing for {missing}")
    rows = []
    for name in STATISTICS:
        w = (float(world[name][0]), float(world[name][-1]))
        r = (float(real[name][0]), float(real[name][-1]))
        rows.append(RangeComparison(name, w, r, w[0] <= r[0] and w[1] >= r[1]))
    return tuple(rows)
