import numpy as np
import pytest
from sklearn.metrics import average_precision_score, roc_auc_score
from sklearn.metrics import roc_curve as sk_roc_curve

from core.metrics.pixel import (
    N_BINS,
    ScoreHistogram,
    average_precision,
    fpr_at_tpr,
    pixel_auroc,
    quantise_scores,
    roc_curve,
)


def synthetic_images(seed: int, n: int = 4, size: int = 32):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obstacle = np.zeros((size, size), np.uint8)
        obstacle[8:20, 10:22] = 1
        scores = np.clip(rng.normal(0.3 + 0.35 * obstacle, 0.2), 0, 1).astype(np.float32)
        rail = (rng.random((size, size)) > 0.2).astype(np.uint8)
        yield scores, obstacle, rail


def pooled(seed: int):
    histogram = ScoreHistogram()
    all_scores, all_labels = [], []
    for scores, obstacle, rail in synthetic_images(seed):
        histogram.update(scores, obstacle, rail)
        keep = rail == 1
        all_scores.append(scores[keep])
        all_labels.append(obstacle[keep])
    return histogram, np.concatenate(all_scores), np.concatenate(all_labels)


def test_quantisation_is_floor_of_100000s():
    scores = np.array([0.0, 0.000005, 0.00001, 0.5, 0.999999, 1.0], dtype=np.float64)
    assert quantise_scores(scores).tolist() == [0, 0, 1, 50000, 99999, 100000]
    as_float32 = np.array([0.3, 0.7], dtype=np.float32)  # 0.30000001, 0.69999999
    assert quantise_scores(as_float32).tolist() == [30000, 69999]
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        quantise_scores(np.array([1.5]))


@pytest.mark.parametrize("seed", [0, 1])
def test_metrics_equal_sklearn_on_quantised_scores(seed):
    histogram, scores, labels = pooled(seed)
    quantised = quantise_scores(scores)
    assert pixel_auroc(histogram) == pytest.approx(roc_auc_score(labels, quantised), abs=1e-12)
    assert average_precision(histogram) == pytest.approx(
        average_precision_score(labels, quantised), abs=1e-12
    )
    fpr, tpr, _ = sk_roc_curve(labels, quantised)
    assert fpr_at_tpr(histogram) == pytest.approx(fpr[tpr >= 0.95].min(), abs=1e-12)


def test_metrics_close_to_sklearn_on_continuous_scores():
    histogram, scores, labels = pooled(2)
    assert pixel_auroc(histogram) == pytest.approx(roc_auc_score(labels, scores), abs=1e-3)
    assert average_precision(histogram) == pytest.approx(
        average_precision_score(labels, scores), abs=1e-3
    )


def test_confident_scores_keep_their_order_in_the_top_bins():
    # A trained detector puts most obstacle pixels (and some rail) just below 1. Here 1 000 bins
    # (the first version) are 1.5e-3 off scikit-learn's AP, 100 001 bins 6e-5.
    rng = np.random.default_rng(3)
    labels = (rng.random(200_000) < 0.1).astype(np.uint8)
    scores = np.where(
        labels == 1, 1.0 - rng.exponential(5e-3, labels.size), rng.beta(1.0, 6.0, labels.size)
    )
    alarm = rng.random(labels.size) < 0.02  # confident false alarms on the rail
    scores[alarm] = 1.0 - rng.exponential(5e-3, int(alarm.sum()))
    scores = np.clip(scores, 0.0, 1.0).astype(np.float32)
    histogram = ScoreHistogram()
    histogram.update(scores, labels)
    assert average_precision(histogram) == pytest.approx(
        average_precision_score(labels, scores), abs=3e-4
    )
    assert pixel_auroc(histogram) == pytest.approx(roc_auc_score(labels, scores), abs=3e-4)


def test_perfect_and_inverted_scores():
    obstacle = np.zeros((4, 4), np.uint8)
    obstacle[:2] = 1
    perfect = ScoreHistogram()
    perfect.update(obstacle.astype(np.float32), obstacle)
    assert pixel_auroc(perfect) == 1.0 and average_precision(perfect) == 1.0
    assert fpr_at_tpr(perfect) == 0.0
    inverted = ScoreHistogram()
    inverted.update(1.0 - obstacle.astype(np.float32), obstacle)
    assert pixel_auroc(inverted) == 0.0
    assert fpr_at_tpr(inverted) == 1.0


def test_roc_endpoints_and_merge():
    a, _, _ = pooled(0)
    b, _, _ = pooled(1)
    both = ScoreHistogram()
    both.merge(a)
    both.merge(b)
    assert both.n_positive == a.n_positive + b.n_positive
    roc = roc_curve(both)
    assert (roc.fpr[0], roc.tpr[0]) == (0.0, 0.0)
    assert (roc.fpr[-1], roc.tpr[-1]) == (1.0, 1.0)
    assert len(roc.fpr) == N_BINS + 1


def test_roc_without_positives_is_an_error():
    histogram = ScoreHistogram()
    histogram.update(np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match="positive"):
        pixel_auroc(histogram)
