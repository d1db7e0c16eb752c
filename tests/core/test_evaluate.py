import json

import numpy as np
import pytest

from core.data.folder import Sample, write_sample
from core.evaluate import (
    REQUIRED_KEYS,
    PrecomputedScores,
    best_setting,
    card_grid,
    clean_flagged,
    describe_default,
    evaluate_folder,
    evaluate_samples,
    grid_at,
    hits_by_obstacle,
    pick_setting,
)
from core.io.images import write_npy

SIZE = 48


def make_samples(n_pos=3, n_neg=3):
    rail = np.zeros((SIZE, SIZE), np.uint8)
    rail[:, 12:36] = 1
    samples = []
    for i in range(n_pos):
        obstacle = np.zeros((SIZE, SIZE), np.uint8)
        top = 6 + 10 * i
        obstacle[top : top + 8, 16:26] = 1
        image = np.full((SIZE, SIZE, 3), 90, np.uint8)
        samples.append(Sample(f"pos{i}", image, rail, obstacle, True, (16, top, 26, top + 8)))
    for i in range(n_neg):
        image = np.full((SIZE, SIZE, 3), 90, np.uint8)
        samples.append(Sample(f"neg{i}", image, rail, None, False, None))
    return samples


class OracleScores:
    """Scores 0.9 on the obstacle, 0.1 elsewhere, plus a stray false alarm on neg0."""

    card = {"localise": {"density_kernel": 7, "threshold": 0.5}}
    name = "oracle"

    def score_sample(self, sample):
        scores = np.full((SIZE, SIZE), 0.1, np.float32)
        if sample.obstacle_mask is not None:
            scores[sample.obstacle_mask == 1] = 0.9
        if sample.name == "neg0":
            scores[30:38, 20:28] = 0.8
        return scores, None


def test_report_has_the_design_keys_and_sane_values():
    calls = []
    report = evaluate_samples(
        OracleScores(), make_samples(), total=6, progress=lambda d, t: calls.append((d, t))
    )
    for key in REQUIRED_KEYS:
        assert key in report
    for key in ("roc", "f1_grid", "per_image", "weights", "data"):
        assert key in report
    assert report["n"] == 6 and report["n_pos"] == 3
    assert report["auroc"] == pytest.approx(1.0)
    assert report["ap"] == pytest.approx(1.0) and report["fpr95"] == 0.0
    assert (report["k"], report["theta"]) == (7, 0.5)  # from the card
    # at the default the three obstacles are found in place and neg0 fires: 2*3 / (2*3 + 1)
    assert report["f1_default"] == pytest.approx(6 / 7)
    assert report["counts_default"] == {"tp": 3, "fp": 1, "fn": 0, "tn": 2}
    # θ between the false alarm's 0.8 and the obstacle's 0.9 is perfect
    assert report["f1_best"] == 1.0 and report["theta_best"] == pytest.approx(0.8)
    assert best_setting(report) == (report["k_best"], report["theta_best"])
    grid = report["f1_grid"]
    assert len(grid["f1"]) == len(grid["kernels"]) == 7 and len(grid["f1"][0]) == 19
    # neg0's false alarm (0.8) is the only clean detection: 1 of 3 below θ 0.8, none above.
    flagged = grid["clean_flagged"][grid["kernels"].index(7)]
    at = {theta: flagged[j] for j, theta in enumerate(grid["thresholds"])}
    assert at[0.5] == pytest.approx(1 / 3) == clean_flagged(report)
    assert at[max(at)] == 0.0
    assert calls[-1] == (6, 6)
    per = {p["name"]: p for p in report["per_image"]}
    assert per["pos1"]["correct"] and per["neg0"]["found"] and not per["neg1"]["found"]
    assert report["weights"] == "oracle"


def test_false_alarms_are_counted_in_regions_at_the_default():
    class TwoStrays(OracleScores):
        """neg0 fires in one place, neg1 in two, pos0 beside its obstacle as well as on it."""

        def score_sample(self, sample):
            scores, _ = super().score_sample(sample)
            if sample.name == "neg1":
                scores[2:10, 14:22] = scores[38:46, 26:34] = 0.8
            if sample.name == "pos0":
                scores[36:44, 14:22] = 0.8
            return scores, None

    report = evaluate_samples(TwoStrays(), make_samples())
    per = {p["name"]: p for p in report["per_image"]}
    assert [per[n]["false_regions"] for n in ("neg0", "neg1", "neg2")] == [1, 2, 0]
    assert (per["pos0"]["regions"], per["pos0"]["false_regions"]) == (2, 1)
    assert per["pos0"]["hit_region"] and per["pos1"]["false_regions"] == 0
    left, top, right, bottom = per["pos0"]["false_boxes"][0]  # the stray at rows 36-44
    assert left <= 18 < right and top <= 40 < bottom
    regions = report["regions_default"]
    assert regions["false_per_image"] == pytest.approx(4 / 6)
    assert regions["false_per_clean_image"] == pytest.approx(1.0)
    assert regions["false_per_positive_image"] == pytest.approx(1 / 3)
    assert regions["clean_with_false"] == pytest.approx(2 / 3)
    assert regions["positives_with_false"] == pytest.approx(1 / 3)
    assert regions["positives_hit"] == 1.0 and regions["max_false"] == 2
    assert report["mask_source"] == "given" and report["mask_iou"] is None


class ProposingOracle:
    """Scores red pixels 0.9; proposes only the upper 15 rows of the rail band as the mask."""

    card = OracleScores.card
    name = "proposing"

    def score(self, image, rail_mask):
        from types import SimpleNamespace

        scores = np.where(image[..., 0] > 200, 0.9, 0.1).astype(np.float32)
        if rail_mask is None:
            rail_mask = np.zeros((SIZE, SIZE), np.uint8)
            rail_mask[:15, 12:36] = 1
        return SimpleNamespace(anomaly_map=scores, rail_mask=rail_mask)


def _red_obstacles(samples):
    for sample in samples:
        if sample.obstacle_mask is not None:
            sample.image[sample.obstacle_mask == 1, 0] = 250
    return samples


def test_proposed_masks_decide_detection_but_not_the_pixel_metrics():
    given = evaluate_samples(ProposingOracle(), _red_obstacles(make_samples()))
    proposed = evaluate_samples(
        ProposingOracle(), _red_obstacles(make_samples()), mask_source="proposed"
    )
    assert given["counts_default"] == {"tp": 3, "fp": 0, "fn": 0, "tn": 3}
    # Only pos0 (rows 6-14) lies inside the proposal; pos1 and pos2 are missed.
    assert proposed["counts_default"] == {"tp": 1, "fp": 0, "fn": 2, "tn": 3}
    assert proposed["regions_default"]["positives_hit"] == pytest.approx(1 / 3)
    # Pixel metrics are over each sample's own rail mask in both modes.
    assert given["auroc"] == proposed["auroc"] == pytest.approx(1.0)
    assert given["pixels"] == proposed["pixels"]
    assert proposed["mask_source"] == "proposed"
    assert proposed["mask_iou"] == pytest.approx(15 / SIZE)
    assert all(p["mask_iou"] == pytest.approx(15 / SIZE) for p in proposed["per_image"])


class GenerousOracle(ProposingOracle):
    """ProposingOracle whose generous proposal is the whole rail band and 4 columns beside it."""

    def __init__(self):
        self.asked = []

    def propose(self, image, *, generous=False):
        self.asked.append(generous)
        mask = np.zeros((SIZE, SIZE), np.uint8)
        mask[:, 12:40] = 1
        return mask


def test_generous_proposals_are_evaluated_through_the_detectors_propose():
    detector = GenerousOracle()
    report = evaluate_samples(detector, _red_obstacles(make_samples()), mask_source="generous")
    assert detector.asked == [True] * 6
    assert report["counts_default"] == {"tp": 3, "fp": 0, "fn": 0, "tn": 3}
    assert report["mask_source"] == "generous"
    assert report["mask_iou"] == pytest.approx(24 / 28)
    with pytest.raises(ValueError, match="propose"):
        evaluate_samples(ProposingOracle(), make_samples(), mask_source="generous")


def test_proposed_masks_need_a_detector_and_the_flag_rule():
    with pytest.raises(ValueError, match="proposed"):
        evaluate_samples(OracleScores(), make_samples(), mask_source="proposed")
    with pytest.raises(ValueError, match="gt='flag'"):
        evaluate_samples(ProposingOracle(), make_samples(), mask_source="proposed", gt="seed")
    with pytest.raises(ValueError, match="mask_source"):
        evaluate_samples(ProposingOracle(), make_samples(), mask_source="exact")


def test_frames_are_judged_on_their_crops_density_as_detect_does():
    import torch

    from core.detect.pipeline import LocalDetector, detect

    class RedIsAnomaly(torch.nn.Module):
        def forward(self, x):
            p = (x[:, 0] * 0.229 + 0.485).clamp(1e-6, 1 - 1e-6)
            return torch.stack([torch.log(p), torch.log1p(-p)], dim=1)

    height, width = 600, 800
    rail = np.zeros((height, width), np.uint8)
    rail[150:, 330:470] = 1
    frames = []
    for name, obstacle in (("clean", False), ("obstacle", True)):
        image = np.full((height, width, 3), 40, np.uint8)
        box = None
        if obstacle:
            image[400:440, 380:420, 0] = 255
            box = (380, 400, 420, 440)
        frames.append(Sample(name, image, rail, None, obstacle, box))
    detector = LocalDetector(
        RedIsAnomaly().eval(), {"localise": {"density_kernel": 7, "threshold": 0.5}}
    )
    report = evaluate_samples(detector, frames, kernels=(7,), thresholds=(0.5,))
    assert report["counts_default"] == {"tp": 1, "fp": 0, "fn": 0, "tn": 1}
    per = {p["name"]: p for p in report["per_image"]}
    for frame in frames:
        expected = detect(frame.image, frame.rail_mask, detector).localisation
        assert per[frame.name]["max_density"] == pytest.approx(expected.max_density)
        assert per[frame.name]["regions"] == len(expected.regions)


def test_default_outside_the_grid_is_still_evaluated():
    report = evaluate_samples(
        OracleScores(), make_samples(), kernels=(7,), thresholds=(0.85,), default=(5, 0.45)
    )
    assert (report["k"], report["theta"]) == (5, 0.45)
    assert report["f1_grid"]["kernels"] == [7] and report["f1_grid"]["thresholds"] == [0.85]
    assert report["f1_best"] == 1.0


def test_no_positive_pixels_gives_null_auroc():
    report = evaluate_samples(OracleScores(), make_samples(n_pos=0))
    assert report["auroc"] is None and report["ap"] is None and report["n_pos"] == 0
    assert report["f1_best"] == 0.0


def test_seed_ground_truth_drops_small_obstacles():
    samples = make_samples()
    tiny = np.zeros((SIZE, SIZE), np.uint8)
    tiny[40, 20] = 1  # one pixel: never > 30 % of a 7x7 window
    samples.append(Sample("speck", samples[0].image, samples[0].rail_mask, tiny, True, None))
    report = evaluate_samples(OracleScores(), samples, gt="seed", kernels=(7, 51))
    assert report["n_pos"] == 3
    assert report["n_pos_per_kernel"]["51"] < report["n_pos_per_kernel"]["7"]


def test_evaluate_folder_with_precomputed_scores(tmp_path):
    data, scores = tmp_path / "data", tmp_path / "scores"
    oracle = OracleScores()
    for sample in make_samples():
        write_sample(data, sample)
        write_npy(scores / f"{sample.name}_score.npy", oracle.score_sample(sample)[0])
    report = evaluate_folder(PrecomputedScores(scores, oracle.card), data)
    assert report["data"] == str(data)
    assert report["f1_default"] == pytest.approx(6 / 7) and report["auroc"] == pytest.approx(1.0)


def test_hits_by_obstacle_counts_found_crops_per_group_and_category():
    per_image = [
        {"name": "f1", "has_obstacle": True, "correct": True},
        {"name": "f2", "has_obstacle": True, "correct": False},
        {"name": "f3", "has_obstacle": True, "correct": True},
        {"name": "c1", "has_obstacle": False, "correct": True},  # a clean twin: not counted
        {"name": "f9", "has_obstacle": True, "correct": True},  # no record: not counted
    ]
    index = [
        {"fishy": "f1", "group": "animals", "category": "cow"},
        {"fishy": "f2", "group": "animals", "category": "cat"},
        {"fishy": "f3", "group": "humans", "category": "person"},
        {"fishy": "c1", "group": "humans", "category": "person"},
        "not a record",
    ]
    assert hits_by_obstacle(per_image, index) == {
        "group": {"animals": {"n": 2, "found": 1}, "humans": {"n": 1, "found": 1}},
        "category": {
            "cat": {"n": 1, "found": 0},
            "cow": {"n": 1, "found": 1},
            "person": {"n": 1, "found": 1},
        },
    }


def test_evaluate_folder_breaks_hits_down_by_obstacle_when_indexed(tmp_path):
    from core.cli.evaluate import summary
    from core.io.images import write_text

    oracle = OracleScores()
    for sample in make_samples():
        write_sample(tmp_path, sample)
    assert "by_obstacle" not in evaluate_folder(oracle, tmp_path)
    write_text(tmp_path / "index.json", "{broken")
    assert "by_obstacle" not in evaluate_folder(oracle, tmp_path)  # optional: never fatal
    index = [{"fishy": f"pos{i}", "group": "objects", "category": "crate"} for i in range(3)]
    write_text(tmp_path / "index.json", json.dumps(index))
    report = evaluate_folder(oracle, tmp_path)
    assert report["by_obstacle"]["group"] == {"objects": {"n": 3, "found": 3}}
    assert "obstacles found at default: objects 3/3" in summary(report)


def test_precomputed_scores_must_match_the_image(tmp_path):
    sample = make_samples(1, 0)[0]
    write_npy(tmp_path / "pos0_score.npy", np.zeros((5, 5), np.float32))
    with pytest.raises(ValueError, match="shape"):
        PrecomputedScores(tmp_path).score_sample(sample)
    with pytest.raises(FileNotFoundError):
        PrecomputedScores(tmp_path).score_sample(make_samples(0, 1)[0])


def test_network_detector_batches_crops_with_the_same_report():
    import torch

    from core.detect.pipeline import LocalDetector

    class RedIsAnomaly(torch.nn.Module):
        def forward(self, x):
            p = (x[:, 0] * 0.229 + 0.485).clamp(1e-6, 1 - 1e-6)  # un-normalised red in [0, 1]
            return torch.stack([torch.log(p), torch.log1p(-p)], dim=1)

    class OneAtATime:
        """Only `score`, so evaluate cannot batch."""

        def __init__(self, detector):
            self.detector, self.card, self.name = detector, detector.card, detector.name

        def score(self, image, rail_mask):
            return self.detector.score(image, rail_mask)

    card = {"name": "red", "localise": {"density_kernel": 7, "threshold": 0.5}}
    samples = make_samples()
    for sample in samples:
        if sample.obstacle_mask is not None:
            sample.image[sample.obstacle_mask == 1, 0] = 250
    batched = evaluate_samples(LocalDetector(RedIsAnomaly().eval(), card), samples)
    single = evaluate_samples(OneAtATime(LocalDetector(RedIsAnomaly().eval(), card)), samples)
    assert batched["auroc"] == single["auroc"] == pytest.approx(1.0)
    assert batched["f1_grid"] == single["f1_grid"]


def test_pick_setting_takes_the_most_conservative_near_best_setting():
    report = {
        "f1_grid": {
            "kernels": [7, 11],
            "thresholds": [0.5, 0.85, 0.9, 0.95],
            "f1": [[0.70, 0.873, 0.86, 0.80], [0.71, 0.865, 0.859, 0.83]],
        }
    }
    # Best 0.873 at (7, 0.85); within 0.02: (7, 0.9) 0.86 and (11, 0.9) 0.859 -> highest θ, then K.
    assert pick_setting(report, 0.02) == (11, 0.9)
    assert pick_setting(report, 0.0) == (7, 0.85)  # no tolerance: the arg-max
    assert pick_setting(report, 0.05) == (11, 0.95)


def test_pick_setting_keeps_false_alarms_provably_under_the_target():
    grid = {
        "kernels": [7, 11],
        "thresholds": [0.85, 0.9, 0.95],
        "f1": [[0.90, 0.88, 0.80], [0.89, 0.86, 0.84]],
        # Of 100 clean crops: 30, 20, 5 / 25, 8, 3 flagged. 95 % upper bounds: 5 -> 10.3 %,
        # 8 -> 14.1 %, 3 -> 7.6 %; every other count is above 15 %.
        "clean_flagged": [[0.30, 0.20, 0.05], [0.25, 0.08, 0.03]],
    }
    report = {"n": 200, "n_pos": 100, "f1_grid": grid}
    # The best F1 (0.90) flags 30 %; shown under 12 %: (7, 0.95) 0.80 and (11, 0.95) 0.84.
    assert pick_setting(report, 0.02, 0.12) == (11, 0.95)
    # Under 15 % admits (11, 0.9) at 0.86; (11, 0.95) is within 0.02 of it and more cautious.
    assert pick_setting(report, 0.02, 0.15) == (11, 0.95)
    assert pick_setting(report, 0.0, 0.15) == (11, 0.9)
    # No target: the most cautious within 0.02 of the arg-max, as before.
    assert pick_setting(report, 0.02, None) == (7, 0.9)
    # 10 clean crops cannot show 12 % (0 of 10 bounds at 26 %): the fewest alarms, best F1.
    few = {"n": 110, "n_pos": 100, "f1_grid": {**grid, "clean_flagged": [[0.3, 0.1, 0.0]] * 2}}
    assert pick_setting(few, 0.02, 0.12) == (11, 0.95)
    # A report without clean crops: the whole grid counts.
    none = {"n": 100, "n_pos": 100, "f1_grid": {**grid, "clean_flagged": [[None] * 3] * 2}}
    assert pick_setting(none) == (7, 0.9)


def test_pick_setting_across_corruptions_pools_their_clean_crops():
    grid = {"kernels": [7, 11], "thresholds": [0.9, 0.95]}
    # 100 clean crops each. Unchanged, (7, 0.9) flags 5 and (11, 0.9) 3; under a colour cast
    # they flag 20 and 9. Pooled over 200: 25 (bound 17.0 %) and 12 (bound 9.6 %), while 9 of
    # the cast's 100 alone would bound at 15.2 %.
    clean = {
        "n_clean": 100,
        "f1_grid": {
            **grid,
            "f1": [[0.95, 0.80], [0.88, 0.82]],
            "clean_flagged": [[0.05, 0.0], [0.03, 0.0]],
        },
    }
    cast = {
        "n_clean": 100,
        "f1_grid": {
            **grid,
            "f1": [[0.85, 0.78], [0.86, 0.80]],
            "clean_flagged": [[0.20, 0.05], [0.09, 0.03]],
        },
    }
    assert pick_setting(clean) == (7, 0.9)
    # Mean F1: (7, 0.9) 0.90 is out (25 of 200); (11, 0.9) 0.87 is in, and nothing else is
    # within 0.02 of it.
    assert pick_setting([clean, cast]) == (11, 0.9)
    assert pick_setting([clean, cast], 0.07) == (11, 0.95)  # 0.81: within 0.07, more cautious
    # No setting holds when a corruption floods the set: the lowest pooled bound wins.
    flood = {
        "n_clean": 100,
        "f1_grid": {**grid, "f1": [[0.5] * 2] * 2, "clean_flagged": [[0.9, 0.6], [0.7, 0.4]]},
    }
    assert pick_setting([clean, cast, flood]) == (11, 0.95)


def test_pick_setting_refuses_reports_over_different_grids():
    one = {"n_clean": 10, "f1_grid": {"kernels": [7], "thresholds": [0.9], "f1": [[0.5]]}}
    other = {"n_clean": 10, "f1_grid": {"kernels": [11], "thresholds": [0.9], "f1": [[0.5]]}}
    with pytest.raises(ValueError, match="grids differ"):
        pick_setting([one, other])
    with pytest.raises(ValueError, match="at least one"):
        pick_setting([])


def test_describe_default_says_which_rule_chose_the_setting():
    assert describe_default({}) == "the best F1 on the validation set"
    bounded = {"rule": "bounded", "set": "the validation set", "flag_target": 0.12}
    assert "best F1 on the validation set, of those shown to flag at most 12%" in describe_default(
        {"localise": {"pick": bounded}}
    )
    # An adapted card from before the record existed: its line's held-out frames chose.
    assert "the line's held-out frames" in describe_default({"adapt": {"base": "local_rf21"}})
    robust = {
        "rule": "robust",
        "flag_target": 0.12,
        "corruptions": ["greyscale", "rain"],
        "at_pick": {
            "none": {"f1": 0.8, "clean_flagged": 0.05},
            "greyscale": {"f1": 0.7, "clean_flagged": 0.09},
            "rain": {"f1": 0.7, "clean_flagged": None},
        },
    }
    text = describe_default({"localise": {"density_kernel": 11, "threshold": 0.95, "pick": robust}})
    assert "under 2 corruptions" in text and "most flagged: 9%, under greyscale" in text


def test_grid_at_reads_one_setting_of_the_grid():
    report = {
        "f1_grid": {
            "kernels": [7, 11],
            "thresholds": [0.9, 0.95],
            "f1": [[0.5, 0.6], [0.7, 0.8]],
            "clean_flagged": [[0.3, None], [0.1, 0.0]],
        }
    }
    assert grid_at(report, 11, 0.9) == {"f1": 0.7, "clean_flagged": 0.1}
    assert grid_at(report, 7, 0.95) == {"f1": 0.6, "clean_flagged": None}
    with pytest.raises(ValueError):
        grid_at(report, 15, 0.9)


def test_card_grid_is_the_recipes_eval_grid_else_the_papers():
    from core.detect.localise import DENSITY_KERNELS, THRESHOLDS

    card = {"resolved_config": {"eval": {"kernels": [7, 11], "thresholds": [0.5, 0.97]}}}
    assert card_grid(card) == ((7, 11), (0.5, 0.97))
    papers = (DENSITY_KERNELS, THRESHOLDS)
    assert card_grid(None) == papers  # an untrained model, scores from elsewhere
    assert card_grid({"model": "patchclass_k21"}) == papers
    assert card_grid({"resolved_config": {"recipe": {}}}) == papers  # a recipe without [eval]
    assert card_grid({"resolved_config": {"eval": {"thresholds": [0.9]}}}) == (
        DENSITY_KERNELS,
        (0.9,),
    )
    for bad in ({"kernels": [8]}, {"thresholds": [1.0]}):
        with pytest.raises(ValueError):
            card_grid({"resolved_config": {"eval": bad}})
