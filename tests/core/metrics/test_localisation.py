import numpy as np
import pytest

from core.detect.localise import localise, sweep_thresholds
from core.metrics.localisation import (
    Counts,
    LocalisationCounter,
    centroid_in_box,
    decisions,
    f1,
    false_regions,
    precision,
    rate_upper_bound,
    recall,
    seed_ground_truth,
)


def test_f1_on_a_hand_computed_confusion_set():
    counts = Counts(tp=3, fp=1, fn=2, tn=4)
    assert precision(counts) == pytest.approx(3 / 4)
    assert recall(counts) == pytest.approx(3 / 5)
    assert f1(counts) == pytest.approx(2 * 0.75 * 0.6 / (0.75 + 0.6))  # = 2/3


def test_zero_denominators_give_zero_not_sentinels():
    assert f1(Counts()) == 0.0
    assert f1(Counts(tn=5)) == 0.0
    assert precision(Counts(fn=3)) == 0.0 and recall(Counts(fp=3)) == 0.0


def blob(shape, box, value=1.0):
    scores = np.zeros(shape, np.float32)
    left, top, right, bottom = box
    scores[top:bottom, left:right] = value
    return scores


def test_centroid_must_be_strictly_inside_the_box():
    scores = blob((30, 30), (10, 10, 13, 13))  # centroid (11, 11)
    sweep = sweep_thresholds(scores, None, 1, (0.5,))
    assert tuple(sweep.centroid_xy[0]) == (11, 11)
    assert decisions(sweep, True, (10, 10, 13, 13))[1][0]
    # box left edge at the centroid column: strict inequality says no
    assert not decisions(sweep, True, (11, 10, 13, 13))[1][0]
    # exclusive right edge one past the centroid column: still inside
    assert decisions(sweep, True, (5, 5, 12, 12))[1][0]
    assert not decisions(sweep, True, (5, 5, 11, 12))[1][0]


def test_centroid_in_box_is_the_same_strict_rule_as_decisions():
    assert centroid_in_box((11, 11), (10, 10, 13, 13))
    assert not centroid_in_box((11, 11), (11, 10, 13, 13))  # on the left edge
    assert centroid_in_box((11, 11), (5, 5, 12, 12))  # exclusive right edge one past it
    assert not centroid_in_box((11, 11), (5, 5, 11, 12))
    assert not centroid_in_box((11, 11), None)


def test_false_regions_counts_every_region_off_the_obstacle():
    scores = blob((40, 60), (5, 5, 9, 9)) + blob((40, 60), (30, 20, 34, 24))
    scores += blob((40, 60), (50, 30, 54, 34))
    regions = localise(scores, None, 1, 0.5).regions
    assert len(regions) == 3
    assert false_regions(regions, None) == list(regions)  # obstacle-free: all three are false
    false = false_regions(regions, (28, 18, 36, 26))  # one sits on the obstacle
    assert [r.centroid_xy for r in false] == [(6, 6), (51, 31)]
    assert false_regions((), (28, 18, 36, 26)) == []


def test_counter_counts_tp_fp_fn_tn():
    shape = (32, 32)
    mask = np.ones(shape, np.uint8)
    counter = LocalisationCounter(kernels=(3,), thresholds=(0.5,))
    box = (8, 8, 16, 16)
    counter.update(blob(shape, box), mask, has_obstacle=True, box=box)  # TP
    counter.update(blob(shape, (20, 20, 28, 28)), mask, has_obstacle=True, box=box)  # wrong: FN
    counter.update(np.zeros(shape, np.float32), mask, has_obstacle=True, box=box)  # missed: FN
    counter.update(blob(shape, box), mask, has_obstacle=False, box=None)  # FP
    counter.update(np.zeros(shape, np.float32), mask, has_obstacle=False, box=None)  # TN
    assert counter.counts(3, 0.5) == Counts(tp=1, fp=1, fn=2, tn=1)
    assert counter.f1_grid()[0, 0] == pytest.approx(2 / (2 + 1 + 2))
    assert counter.n_positive.tolist() == [3]


def test_clean_flagged_grid_is_the_share_of_clean_images_with_a_detection():
    shape = (32, 32)
    mask = np.ones(shape, np.uint8)
    box = (8, 8, 16, 16)
    counter = LocalisationCounter(kernels=(3,), thresholds=(0.3, 0.7))
    assert np.isnan(counter.clean_flagged_grid()).all()  # no clean image yet
    counter.update(blob(shape, box), mask, has_obstacle=True, box=box)  # never counted here
    counter.update(blob(shape, (20, 20, 28, 28), 0.5), mask, has_obstacle=False, box=None)
    counter.update(blob(shape, box, 0.9), mask, has_obstacle=False, box=None)
    counter.update(np.zeros(shape, np.float32), mask, has_obstacle=False, box=None)
    # θ = 0.3 fires on the 0.5 and the 0.9 clean images, θ = 0.7 on the 0.9 one only.
    np.testing.assert_allclose(counter.clean_flagged_grid(), [[2 / 3, 1 / 3]])
    counts = counter.counts(3, 0.7)
    assert counter.clean_flagged_grid()[0, 1] == counts.fp / (counts.fp + counts.tn)


def test_rate_upper_bound_matches_the_binomial_tail():
    from scipy.stats import binom

    n = 84
    hits = np.array([0, 3, 6, 40, 83])
    bound = rate_upper_bound(hits, n)
    # Clopper-Pearson: at the bound, seeing `hits` or fewer has probability 1 - confidence.
    np.testing.assert_allclose(binom.cdf(hits, n, bound), 0.05, rtol=1e-6)
    assert bound[0] == pytest.approx(1 - 0.05 ** (1 / n))  # zero hits: closed form
    assert np.all(np.diff(bound) > 0) and np.all(bound > hits / n)
    assert rate_upper_bound(n, n) == 1.0
    assert np.isnan(rate_upper_bound(np.array([np.nan, 1.0]), 10)[0])
    with pytest.raises(ValueError, match="hits"):
        rate_upper_bound(11, 10)
    with pytest.raises(ValueError, match="confidence"):
        rate_upper_bound(1, 10, confidence=1.0)


def test_best_setting_and_grid_shape():
    shape = (40, 40)
    mask = np.ones(shape, np.uint8)
    box = (10, 10, 20, 20)
    counter = LocalisationCounter(kernels=(11, 3), thresholds=(0.9, 0.3))
    counter.update(blob(shape, box, 0.6), mask, has_obstacle=True, box=box)
    counter.update(np.full(shape, 0.2, np.float32), mask, has_obstacle=False, box=None)
    assert counter.kernels == (3, 11) and counter.thresholds == (0.3, 0.9)
    grid = counter.f1_grid()
    assert grid.shape == (2, 2)
    # θ = 0.9 never fires; θ = 0.3 finds the blob, not the 0.2 background
    assert grid[:, 1].tolist() == [0.0, 0.0]
    assert counter.best() == (3, 0.3, 1.0)


def test_seed_ground_truth_depends_on_kernel():
    obstacle = np.zeros((40, 40), np.uint8)
    obstacle[10:13, 10:13] = 1  # 9 px: fills 100 % of a 3x3 window, 9/49 of a 7x7
    rail = np.ones((40, 40), np.uint8)
    assert seed_ground_truth(obstacle, rail, 3) == (True, (10, 10, 13, 13))
    assert seed_ground_truth(obstacle, rail, 7)[0] is False
    assert seed_ground_truth(obstacle, np.zeros_like(rail), 3) == (False, None)


def test_seed_mode_needs_obstacle_masks():
    counter = LocalisationCounter(kernels=(3,), thresholds=(0.5,), gt="seed")
    with pytest.raises(ValueError, match="obstacle mask"):
        counter.update(np.zeros((8, 8), np.float32), np.ones((8, 8)), has_obstacle=True, box=None)
    # a negative without a mask is simply obstacle-free
    counter.update(np.zeros((8, 8), np.float32), np.ones((8, 8)), has_obstacle=False, box=None)
    assert counter.counts(3, 0.5).tn == 1
