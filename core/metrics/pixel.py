"""Pixel AUROC, average precision and FPR at 95 % TPR from streamed score histograms (seed §7.4).

Scores are quantised to bin = floor(SCALE·s) with SCALE = 100 000, N_BINS = 100 001 bins (s = 1
lands in the last), and counted per class. The ROC is read off the histograms at every integer
threshold, so the metrics equal scikit-learn's on the quantised scores exactly and never hold more
than 2 x N_BINS counts (1.6 MB), however many images are streamed through. Against continuous
scores the quantisation costs ~1e-4 AP: a confident detector piles its obstacle pixels into the
top bins, and with 1 000 bins (the first version) its AP came out 0.005 low.

Which pixels count: the rail pixels (evaluation mask E) of images that contain an obstacle;
positives are the obstacle pixels inside E, negatives the other rail pixels of those images.

Pixel AUROC favours smooth maps: near an obstacle's edge a smoother map ranks the pixels better.
Blurring `local_rf21`'s maps with a Gaussian of σ = 1.5 px raised AUROC from 0.905 to 0.915 on the
held-out world style and from 0.885 to 0.893 in distribution, while F1_best moved from 0.841 to
0.850 and from 0.783 to 0.773 (docs/BENCHMARKS.md, twenty-fourth session). When two detectors'
maps differ in smoothness, compare their F1 too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCALE = 100_000
N_BINS = SCALE + 1  # bins 0..SCALE of floor(SCALE·s)


def quantise_scores(scores: np.ndarray) -> np.ndarray:
    """Bin index floor(SCALE·s) of scores in [0, 1].

    The product is taken in float64, where SCALE·s is exact for any float32 s (24 + 17 bits), so a
    score stored as float32 0.3 (= 0.30000001) goes to bin 30000 and 0.7 (= 0.69999999) to bin
    69999, reproducibly.

    Returns:
        int64 array of the same shape, values 0..SCALE.

    Raises:
        ValueError: a score is outside [0, 1] or NaN.
    """
    values = np.asarray(scores, dtype=np.float64)
    if values.size:
        lo, hi = float(values.min()), float(values.max())
        if not (0.0 <= lo and hi <= 1.0):
            raise ValueError(f"scores must be in [0, 1], found range [{lo}, {hi}]")
    return np.floor(values * float(SCALE)).astype(np.int64)


@dataclass(frozen=True, slots=True)
class RocCurve:
    """ROC points from the highest threshold to the lowest, (0, 0) first and (1, 1) last.

    Attributes:
        fpr: (N_BINS + 1,) float64 false-positive rates.
        tpr: (N_BINS + 1,) float64 true-positive rates.
        thresholds: (N_BINS + 1,) int bin thresholds: a pixel is positive when bin >= threshold
            (N_BINS = nothing positive, 0 = everything).
    """

    fpr: np.ndarray
    tpr: np.ndarray
    thresholds: np.ndarray


class ScoreHistogram:
    """Per-class counts of quantised pixel scores, accumulated image by image.

    Holds state (two N_BINS histograms) and nothing else; the metrics are pure reads of it.
    """

    def __init__(self) -> None:
        self.positive = np.zeros(N_BINS, dtype=np.int64)
        self.negative = np.zeros(N_BINS, dtype=np.int64)
        self.images = 0

    def update(
        self, scores: np.ndarray, obstacle_mask: np.ndarray, eval_mask: np.ndarray | None = None
    ) -> None:
        """Add one image's pixels.

        Args:
            scores: (H, W) float in [0, 1], 1 = anomalous.
            obstacle_mask: (H, W) {0, 1}, 1 = obstacle pixel (the positives).
            eval_mask: (H, W) {0, 1} evaluation mask E (rail pixels); None = every pixel.

        Raises:
            ValueError: shapes differ or scores are outside [0, 1].
        """
        scores = np.asarray(scores)
        obstacle = np.asarray(obstacle_mask) != 0
        if obstacle.shape != scores.shape:
            raise ValueError(f"obstacle_mask shape {obstacle.shape} != scores shape {scores.shape}")
        if eval_mask is not None:
            keep = np.asarray(eval_mask) != 0
            if keep.shape != scores.shape:
                raise ValueError(f"eval_mask shape {keep.shape} != scores shape {scores.shape}")
            bins = quantise_scores(scores[keep])
            obstacle = obstacle[keep]
        else:
            bins = quantise_scores(scores.ravel())
            obstacle = obstacle.ravel()
        self.positive += np.bincount(bins[obstacle], minlength=N_BINS)
        self.negative += np.bincount(bins[~obstacle], minlength=N_BINS)
        self.images += 1

    def merge(self, other: ScoreHistogram) -> None:
        """Add another histogram's counts (e.g. from a parallel worker)."""
        self.positive += other.positive
        self.negative += other.negative
        self.images += other.images

    @property
    def n_positive(self) -> int:
        return int(self.positive.sum())

    @property
    def n_negative(self) -> int:
        return int(self.negative.sum())


def roc_curve(histogram: ScoreHistogram) -> RocCurve:
    """ROC at every integer bin threshold N_BINS (nothing positive) down to 0 (everything).

    Raises:
        ValueError: the histogram has no positive or no negative pixel (the ROC is undefined).
    """
    n_pos, n_neg = histogram.n_positive, histogram.n_negative
    if n_pos == 0 or n_neg == 0:
        raise ValueError(
            f"ROC needs positive and negative pixels, got {n_pos} obstacle and {n_neg} rail pixels"
        )
    # Counts at or above each threshold, from bin SCALE down to bin 0, with the empty set first.
    tp = np.concatenate([[0], np.cumsum(histogram.positive[::-1])])
    fp = np.concatenate([[0], np.cumsum(histogram.negative[::-1])])
    thresholds = np.arange(N_BINS, -1, -1)
    return RocCurve(fpr=fp / n_neg, tpr=tp / n_pos, thresholds=thresholds)


def pixel_auroc(histogram: ScoreHistogram) -> float:
    """Area under the ROC (trapezoids, ties counted half, as scikit-learn)."""
    roc = roc_curve(histogram)
    return float(np.trapezoid(roc.tpr, roc.fpr))


def average_precision(histogram: ScoreHistogram) -> float:
    """Average precision Σ (R_n - R_{n-1}) P_n over the bin thresholds (scikit-learn's definition).

    Raises:
        ValueError: no positive pixel.
    """
    n_pos = histogram.n_positive
    if n_pos == 0:
        raise ValueError("average precision needs at least one obstacle pixel")
    tp = np.cumsum(histogram.positive[::-1]).astype(np.float64)
    fp = np.cumsum(histogram.negative[::-1]).astype(np.float64)
    gained = histogram.positive[::-1] > 0  # only thresholds that add recall contribute
    precision = tp[gained] / (tp[gained] + fp[gained])
    recall_step = histogram.positive[::-1][gained] / n_pos
    return float(np.sum(recall_step * precision))


def fpr_at_tpr(histogram: ScoreHistogram, target_tpr: float = 0.95) -> float:
    """Lowest FPR among the bin thresholds whose TPR reaches `target_tpr` (no interpolation)."""
    if not 0.0 < target_tpr <= 1.0:
        raise ValueError(f"target_tpr must be in (0, 1], got {target_tpr}")
    roc = roc_curve(histogram)
    # tpr and fpr are non-decreasing along the curve, so the first point reaching the target wins.
    first = int(np.argmax(roc.tpr >= target_tpr - 1e-12))
    return float(roc.fpr[first])


def downsample_roc(roc: RocCurve, max_points: int = 200) -> dict[str, list[float]]:
    """ROC as JSON lists of at most ~`max_points` points, both ends kept (for reports, plots)."""
    n = len(roc.fpr)
    step = max(1, int(np.ceil(n / max_points)))
    index = np.unique(np.concatenate([np.arange(0, n, step), [n - 1]]))
    return {
        "fpr": [round(float(v), 6) for v in roc.fpr[index]],
        "tpr": [round(float(v), 6) for v in roc.tpr[index]],
    }
