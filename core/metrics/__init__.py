"""Metrics: pixel-level ROC from streamed histograms, image-level detection counts and F1."""

from core.metrics.localisation import Counts, LocalisationCounter, f1, precision, recall
from core.metrics.pixel import (
    ScoreHistogram,
    average_precision,
    fpr_at_tpr,
    pixel_auroc,
    quantise_scores,
    roc_curve,
)

__all__ = [
    "Counts",
    "LocalisationCounter",
    "ScoreHistogram",
    "average_precision",
    "f1",
    "fpr_at_tpr",
    "pixel_auroc",
    "precision",
    "quantise_scores",
    "recall",
    "roc_curve",
]
