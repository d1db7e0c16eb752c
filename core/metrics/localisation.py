r"""Image-level detection counts and F1 over a (K_d, θ) grid (seed §7.5-7.6, "conf_correct").

One image is one decision. With the paper's single centroid c = (c_x, c_y):

| ground truth \\ prediction | found and l < c_x < r and t < c_y < b | otherwise        |
|----------------------------|----------------------------------------|------------------|
| has obstacle               | TP                                     | FN               |
| no obstacle                | FP if found                            | TN if not found  |

A detection in the wrong place on a positive image is an FN only, never also an FP. Boxes are
(left, top, right, bottom) with right/bottom exclusive, and the inequalities are strict, as in the
seed (so the centroid must lie in [l + 1, r - 1] x [t + 1, b - 1]).

Ground truth. By default (`gt="flag"`) an image is positive when its folder-format NAME.txt flag
is 1, with the box from NAME.txt: one definition for every K_d. The seed instead calls an image
positive when max(box_{K_d}(g)) > 0.3 for the in-rail obstacle mask g, so its positive set changes
with K_d (seed §7.3, bug list item 19); `gt="seed"` reproduces that for comparison with the paper
and needs NAME_obstacle.png.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from core.detect.localise import (
    DENSITY_KERNELS,
    THRESHOLDS,
    ThresholdSweep,
    check_kernel,
    density_map,
    sweep_density,
    sweep_thresholds,
)

GroundTruthMode = Literal["flag", "seed"]
SEED_GT_DENSITY = 0.3  # seed §7.3: positive when the in-rail obstacle fills > 30 % of a K_d window


@dataclass(frozen=True, slots=True)
class Counts:
    """Confusion counts of image-level decisions."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    @property
    def n(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    def to_json(self) -> dict[str, int]:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "tn": self.tn}


def precision(counts: Counts) -> float:
    """TP / (TP + FP); 0 when nothing was predicted positive (no sentinel values)."""
    denominator = counts.tp + counts.fp
    return counts.tp / denominator if denominator else 0.0


def recall(counts: Counts) -> float:
    """TP / (TP + FN) (TPR); 0 when there is no positive image."""
    denominator = counts.tp + counts.fn
    return counts.tp / denominator if denominator else 0.0


def f1(counts: Counts) -> float:
    """F1 = 2·TPR·PPV / (TPR + PPV) = 2TP / (2TP + FP + FN); 0 when TP = 0.

    The seed's 99999 / -1 sentinels for empty denominators are not reproduced: with no true
    positive there is no useful detector, and F1 = 0 sorts such settings last.
    """
    denominator = 2 * counts.tp + counts.fp + counts.fn
    return 2 * counts.tp / denominator if denominator else 0.0


def check_box(box: Sequence[int] | None) -> tuple[int, int, int, int] | None:
    """Validate a (left, top, right, bottom) box with exclusive right/bottom."""
    if box is None:
        return None
    values = tuple(int(v) for v in box)
    if len(values) != 4:
        raise ValueError(f"box must be (left, top, right, bottom), got {box!r}")
    left, top, right, bottom = values
    if right <= left or bottom <= top:
        raise ValueError(f"box must have right > left and bottom > top (exclusive), got {values}")
    return values  # type: ignore[return-value]


def centroid_in_box(centroid_xy: Sequence[int], box: Sequence[int] | None) -> bool:
    """The paper's hit: the centroid (x, y) strictly inside box (l, t, r, b); False for no box."""
    if box is None:
        return False
    left, top, right, bottom = check_box(box)
    x, y = centroid_xy
    return bool(left < x < right and top < y < bottom)


def false_regions(regions: Sequence[Any], box: Sequence[int] | None) -> list[Any]:
    """Detected regions whose centroid is not strictly inside the obstacle's box.

    Args:
        regions: `core.detect.localise.Region`-like objects with ``centroid_xy``.
        box: the ground-truth (l, t, r, b), exclusive, or None for an obstacle-free image (then
            every region is false).

    Returns:
        Those regions, in order: a whole frame's false alarms, as a driver would see them.
    """
    return [r for r in regions if not centroid_in_box(r.centroid_xy, box)]


def decisions(
    sweep: ThresholdSweep, has_obstacle: bool, box: Sequence[int] | None
) -> tuple[np.ndarray, np.ndarray]:
    """Per θ: (found, correct), (T,) bool each; correct = found and centroid strictly in the box."""
    found = sweep.found.copy()
    if not has_obstacle or box is None:
        return found, np.zeros_like(found)
    left, top, right, bottom = check_box(box)
    cx, cy = sweep.centroid_xy[:, 0], sweep.centroid_xy[:, 1]
    inside = (left < cx) & (cx < right) & (top < cy) & (cy < bottom)
    return found, found & inside


def seed_ground_truth(
    obstacle_mask: np.ndarray, rail_mask: np.ndarray, density_kernel: int
) -> tuple[bool, tuple[int, int, int, int] | None]:
    """Seed quirk: has_obstacle = max(box_{K_d}(g)) > 0.3 for g = in-rail obstacle pixels.

    Returns:
        (has_obstacle, box of g or None when g is empty), box right/bottom exclusive.
    """
    g = (np.asarray(obstacle_mask) != 0) & (np.asarray(rail_mask) != 0)
    if not g.any():
        return False, None
    ys, xs = np.nonzero(g)
    box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    density = density_map(g.astype(np.float32), None, density_kernel)
    return bool(density.max() > np.float32(SEED_GT_DENSITY)), box


@dataclass(frozen=True, slots=True)
class ImageDecision:
    """What happened on one image at every (K_d, θ) of the grid.

    Attributes:
        sweeps: one ThresholdSweep per K_d, in grid order.
        has_obstacle: (K,) bool ground truth per K_d (constant unless gt="seed").
        found: (K, T) bool.
        correct: (K, T) bool.
    """

    sweeps: tuple[ThresholdSweep, ...]
    has_obstacle: np.ndarray
    found: np.ndarray
    correct: np.ndarray


def rate_upper_bound(hits, n: int, confidence: float = 0.95) -> np.ndarray:
    """One-sided Clopper-Pearson upper confidence bound of a rate seen as `hits` of `n`.

    The rate's true value lies below the bound with probability at least `confidence`: with 0
    alarms on 84 clean crops it is 3.5 %, with 6 of 84 it is 13.6 %.

    Args:
        hits: counts in [0, n] (scalar or array; NaN passes through).
        n: trials (> 0).
        confidence: in (0, 1).

    Returns:
        Bounds in (0, 1], the shape of `hits` (1 where hits == n).
    """
    from scipy.stats import beta

    if n < 1 or not 0.0 < confidence < 1.0:
        raise ValueError(f"need n >= 1 and confidence in (0, 1), got {n}, {confidence}")
    hits = np.asarray(hits, dtype=np.float64)
    if np.any(hits[~np.isnan(hits)] < 0) or np.any(hits[~np.isnan(hits)] > n):
        raise ValueError(f"hits must lie in [0, {n}]")
    below = np.where(hits < n, hits, 0.0)  # keeps beta's arguments valid where hits == n
    bound = beta.ppf(confidence, below + 1.0, n - below)
    return np.where(np.isnan(hits), np.nan, np.where(hits >= n, 1.0, bound))


class LocalisationCounter:
    """Accumulates TP/FP/FN/TN over images for every (K_d, θ) in a grid.

    Per image and K_d the density is computed once and all θ are read from it
    (`core.detect.localise.sweep_thresholds`).

    Args:
        kernels: K_d values, odd px.
        thresholds: θ values in [0, 1).
        gt: "flag" (NAME.txt flag and box, K_d-independent) or "seed" (§7.3 density rule).
    """

    def __init__(
        self,
        kernels: Sequence[int] = DENSITY_KERNELS,
        thresholds: Sequence[float] = THRESHOLDS,
        gt: GroundTruthMode = "flag",
    ) -> None:
        if gt not in ("flag", "seed"):
            raise ValueError(f"gt must be 'flag' or 'seed', got {gt!r}")
        if not kernels or not thresholds:
            raise ValueError("kernels and thresholds must not be empty")
        # Sorted, so argmax's "first maximum" means the smallest K_d, then the smallest θ.
        self.kernels = tuple(sorted({check_kernel(k) for k in kernels}))
        self.thresholds = tuple(sorted({float(t) for t in thresholds}))
        self.gt = gt
        # [..., 0..3] = tp, fp, fn, tn
        self._counts = np.zeros((len(self.kernels), len(self.thresholds), 4), dtype=np.int64)
        self.n_positive = np.zeros(len(self.kernels), dtype=np.int64)
        self.n_images = 0

    def update(
        self,
        anomaly_map: np.ndarray,
        rail_mask: np.ndarray,
        *,
        has_obstacle: bool,
        box: Sequence[int] | None,
        obstacle_mask: np.ndarray | None = None,
        density_of: Callable[[int], np.ndarray] | None = None,
    ) -> ImageDecision:
        """Add one image and return its decisions.

        Args:
            anomaly_map: (H, W) float in [0, 1].
            rail_mask: (H, W) {0, 1}, the evaluation mask E.
            has_obstacle: ground-truth flag (gt="flag").
            box: ground-truth (l, t, r, b), exclusive; None for negatives.
            obstacle_mask: (H, W) {0, 1}; required for flagged positives when gt="seed".
            density_of: K_d -> (H, W) ρ, for an image whose density is not the K_d mean of
                `anomaly_map` inside `rail_mask` (a frame localised in its crops,
                `ScoreResult.density`); None: that mean.
        """
        if self.gt == "seed" and obstacle_mask is None and has_obstacle:
            raise ValueError("gt='seed' needs the obstacle mask (NAME_obstacle.png) of positives")
        if has_obstacle and box is None and self.gt == "flag":
            raise ValueError("a positive image needs its box (NAME.txt left top right bottom)")
        sweeps, truths, found_rows, correct_rows = [], [], [], []
        for k in self.kernels:
            if self.gt == "seed" and obstacle_mask is None:
                positive, gt_box = False, None  # a flag-0 image without a mask: nothing pasted
            elif self.gt == "seed":
                positive, gt_box = seed_ground_truth(obstacle_mask, rail_mask, k)
            else:
                positive, gt_box = bool(has_obstacle), check_box(box) if has_obstacle else None
            if density_of is None:
                sweep = sweep_thresholds(anomaly_map, rail_mask, k, self.thresholds)
            else:
                sweep = sweep_density(density_of(k), k, self.thresholds)
            found, correct = decisions(sweep, positive, gt_box)
            sweeps.append(sweep)
            truths.append(positive)
            found_rows.append(found)
            correct_rows.append(correct)
        decision = ImageDecision(
            tuple(sweeps), np.asarray(truths), np.stack(found_rows), np.stack(correct_rows)
        )
        self.add(decision)
        return decision

    def add(self, decision: ImageDecision) -> None:
        """Count one image's decisions into the grid."""
        positive = decision.has_obstacle[:, None]
        found, correct = decision.found, decision.correct
        self._counts[..., 0] += positive & correct
        self._counts[..., 1] += ~positive & found
        self._counts[..., 2] += positive & ~correct
        self._counts[..., 3] += ~positive & ~found
        self.n_positive += decision.has_obstacle
        self.n_images += 1

    def _index(self, density_kernel: int, threshold: float) -> tuple[int, int]:
        try:
            i = self.kernels.index(int(density_kernel))
        except ValueError:
            raise ValueError(f"K_d {density_kernel} is not in the grid {self.kernels}") from None
        matches = [j for j, t in enumerate(self.thresholds) if abs(t - float(threshold)) < 1e-9]
        if not matches:
            raise ValueError(f"θ {threshold} is not in the grid {self.thresholds}")
        return i, matches[0]

    def counts(self, density_kernel: int, threshold: float) -> Counts:
        """Confusion counts at one grid point."""
        i, j = self._index(density_kernel, threshold)
        return Counts(*(int(v) for v in self._counts[i, j]))

    def f1_grid(self) -> np.ndarray:
        """(K, T) float64 F1 per grid point (rows = K_d, columns = θ)."""
        tp, fp, fn = (self._counts[..., i].astype(np.float64) for i in range(3))
        denominator = 2 * tp + fp + fn
        return np.divide(2 * tp, denominator, out=np.zeros_like(tp), where=denominator > 0)

    def clean_flagged_grid(self) -> np.ndarray:
        """(K, T) float64: fraction of the obstacle-free images with a detection per grid point.

        FP / (FP + TN): an obstacle-free image counts as FP when anything is detected on it. NaN
        everywhere when no obstacle-free image was counted.
        """
        fp, tn = (self._counts[..., i].astype(np.float64) for i in (1, 3))
        clean = fp + tn
        return np.divide(fp, clean, out=np.full_like(fp, np.nan), where=clean > 0)

    def best(self) -> tuple[int, float, float]:
        """(K_d, θ, F1) maximising F1; ties go to the smaller K_d, then the smaller θ."""
        grid = self.f1_grid()
        i, j = np.unravel_index(int(np.argmax(grid)), grid.shape)  # argmax keeps the first maximum
        return self.kernels[i], self.thresholds[j], float(grid[i, j])
