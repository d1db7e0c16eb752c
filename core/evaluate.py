"""Evaluate a detector on a folder-format data set: pixel AUROC / AP / FPR95 and F1 over (K_d, θ).

The protocol is the seed's (§7.4-7.6) with its bugs fixed (§12 items 19-24):

- Evaluation mask E = the rail mask NAME_mask.png; scores outside E do not count.
- Pixel metrics pool the E pixels of every positive image that has NAME_obstacle.png: obstacle
  pixels inside E are positives, the other E pixels negatives. Scores are binned floor(100000·s)
  (`core.metrics.pixel`).
- Image level: density ρ = box_{K_d}(s·E), found = max ρ > θ, the paper's ρ_θ-weighted centroid;
  TP = found and centroid strictly inside the ground-truth box ("conf_correct"; a misplaced
  detection on a positive is an FN only), FP = found on a negative. F1 = 2TP / (2TP + FP + FN).
- Ground truth ("flag", default): positive = NAME.txt flag 1, box from NAME.txt, the same for every
  K_d. "seed" reproduces the seed's K_d-dependent rule (in-rail obstacle fills > 30 % of a K_d
  window, box = in-rail obstacle pixels); it needs NAME_obstacle.png.
- Every image is evaluated (the seed stopped after 4001).
- Full frames (> 512 px) are scored in crops along the track; rail pixels no crop reaches keep
  score 0 and still count (as "railway"), so a detector is not rewarded for missing the far field.
- Beyond the seed: where the folder has the ``index.json`` that `python -m core data fishy`
  writes, the report also counts the obstacle crops found at the default setting per obstacle
  group and category (``by_obstacle``), to show *which* obstacles a detector misses.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from core.detect.localise import (
    DENSITY_KERNELS,
    THRESHOLDS,
    check_kernel,
    check_threshold,
    localise,
    localise_density,
)
from core.metrics.localisation import (
    Counts,
    GroundTruthMode,
    LocalisationCounter,
    f1,
    false_regions,
)
from core.metrics.localisation import precision as precision_of
from core.metrics.localisation import recall as recall_of
from core.metrics.pixel import (
    ScoreHistogram,
    average_precision,
    downsample_roc,
    fpr_at_tpr,
    pixel_auroc,
    roc_curve,
)

Progress = Callable[[int, int], None]
# Where an evaluated detector looks: each sample's own rail mask, the proposal `core detect` uses
# without a mask (P(rail) >= 0.5, gaps filled), or the seed's generous proposal (P(rail) >= 0.1).
EvalMaskSource = Literal["given", "proposed", "generous"]
PROPOSED_SOURCES = ("proposed", "generous")
# on_scored(sample, anomaly map (H, W) float32, evaluation mask (H, W) bool), once per image.
ScoredHook = Callable[[Any, np.ndarray, np.ndarray], None]
REQUIRED_KEYS = (
    "auroc",
    "ap",
    "fpr95",
    "f1_best",
    "k_best",
    "theta_best",
    "f1_default",
    "k",
    "theta",
    "n",
    "n_pos",
)
# PatchClass21 in the paper (seed §7.7), for score folders evaluated without a card.
FALLBACK_SETTING = (11, 0.95)


class PrecomputedScores:
    """Anomaly maps read from NAME_score.npy files (e.g. written by `python -m core score`).

    Lets `evaluate_folder` judge maps made by any implementation with the same protocol.

    Args:
        scores_dir: folder holding NAME_score.npy, (H, W) float in [0, 1], per image NAME.
        card: a weights card for the default (K_d, θ), or None.
        name: label for the report's `weights` key.
    """

    def __init__(
        self, scores_dir: str | os.PathLike, card: dict | None = None, name: str = ""
    ) -> None:
        self.scores_dir = Path(scores_dir)
        if not self.scores_dir.is_dir():
            raise FileNotFoundError(f"{self.scores_dir}: no such scores folder")
        self.card = dict(card or {})
        self.name = name or f"scores:{self.scores_dir}"

    def score_sample(self, sample: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """(anomaly map, None); the sample's own rail mask is the evaluation mask."""
        path = self.scores_dir / f"{sample.name}_score.npy"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no score file for image {sample.name!r}")
        scores = np.load(path, allow_pickle=False)
        expected = tuple(np.asarray(sample.image).shape[:2])
        if scores.shape != expected:
            raise ValueError(f"{path}: shape {scores.shape} but the image is {expected}")
        if not np.issubdtype(scores.dtype, np.floating):
            raise ValueError(f"{path}: scores must be floating point, got {scores.dtype}")
        return scores.astype(np.float32, copy=False), None


def _default_setting(detector: Any) -> tuple[int, float]:
    card = getattr(detector, "card", None) or {}
    setting = card.get("localise") or {}
    k = setting.get("density_kernel", FALLBACK_SETTING[0])
    t = setting.get("threshold", FALLBACK_SETTING[1])
    return check_kernel(k), check_threshold(t)


@dataclass(frozen=True, slots=True)
class _Scored:
    """One evaluated image: its anomaly map, E, the detection mask and (frames) its density."""

    sample: Any
    scores: np.ndarray
    eval_mask: np.ndarray
    detection_mask: np.ndarray
    density_of: Callable[[int], np.ndarray] | None = None

    def localise(self, kernel: int, threshold: float):
        if self.density_of is None:
            return localise(self.scores, self.detection_mask, kernel, threshold)
        return localise_density(self.density_of(kernel), kernel, threshold)


def _score(detector: Any, sample: Any, mask_source: EvalMaskSource = "given") -> _Scored:
    """Anomaly map, evaluation mask E, detection mask and density of one sample.

    E is the sample's own rail mask. The detection mask is where the detector looks: E itself,
    or with ``mask_source="proposed"`` the rail-mask network's proposal, which also places the
    crops of a full frame (what `core detect` does without ``--mask``; "generous": the seed's
    generous proposal instead). A frame scored in crops carries its own density
    (`ScoreResult.density`: ρ at the crops' scale).
    """
    density_of = None
    if hasattr(detector, "score_sample"):  # precomputed maps; `evaluate_samples` refuses proposals
        scores, used = detector.score_sample(sample)
    else:
        if mask_source == "proposed":
            looked_in = None  # the detector proposes, as `core detect` does without a mask
        elif mask_source == "generous":
            looked_in = detector.propose(sample.image, generous=True)
        else:
            looked_in = sample.rail_mask
        result = detector.score(sample.image, looked_in)
        scores, used = result.anomaly_map, result.rail_mask
        if getattr(result, "crop_maps", None) is not None:
            density_of = result.density
    mask = sample.rail_mask if sample.rail_mask is not None else used
    if mask is None:
        raise ValueError(f"image {sample.name!r} has no rail mask (NAME_mask.png)")
    exact = np.asarray(mask) != 0
    detection = (np.asarray(used) != 0) if mask_source in PROPOSED_SOURCES else exact
    return _Scored(sample, scores, exact, detection, density_of)


def _scored_samples(detector: Any, samples: Iterable[Any], mask_source: EvalMaskSource = "given"):
    """Yield a `_Scored` per sample, in order.

    Crop-sized images with a rail mask go through the network `tiling.batch_size` at a time
    (one forward per batch instead of per image: ~5x faster on a GPU for 224 crops).
    """
    batched = (
        mask_source == "given"
        and callable(getattr(detector, "score_crops", None))
        and not hasattr(detector, "score_sample")
    )
    if not batched:
        for sample in samples:
            yield _score(detector, sample, mask_source)
        return
    limit = detector.tiling.batch_size
    pending: list[Any] = []

    def flush():
        maps = detector.score_crops(np.stack([np.asarray(p.image) for p in pending]))
        for done, scores in zip(pending, maps, strict=True):
            mask = np.asarray(done.rail_mask) != 0
            yield _Scored(done, scores, mask, mask)
        pending.clear()

    for sample in samples:
        image = np.asarray(sample.image)
        batchable = sample.rail_mask is not None and detector.is_crop_sized(image.shape)
        if pending and (
            not batchable or image.shape != pending[0].image.shape or len(pending) >= limit
        ):
            yield from flush()
        if batchable:
            pending.append(sample)
        else:
            yield _score(detector, sample)
    if pending:
        yield from flush()


def mask_iou(proposed: np.ndarray, exact: np.ndarray) -> float | None:
    """Intersection over union of two rail masks (bool (H, W)); None when both are empty."""
    union = int(np.count_nonzero(proposed | exact))
    return int(np.count_nonzero(proposed & exact)) / union if union else None


def _region_summary(per_image: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """False alarms at the default setting counted in regions, as a whole frame shows them."""
    clean = [r for r in per_image if not r["has_obstacle"]]
    positive = [r for r in per_image if r["has_obstacle"]]

    def mean(rows, key):
        return float(np.mean([r[key] for r in rows])) if rows else None

    def share(rows):
        return float(np.mean([r["false_regions"] > 0 for r in rows])) if rows else None

    return {
        "false_per_image": mean(per_image, "false_regions"),
        "false_per_clean_image": mean(clean, "false_regions"),
        "false_per_positive_image": mean(positive, "false_regions"),
        "clean_with_false": share(clean),
        "positives_with_false": share(positive),
        "positives_hit": mean(positive, "hit_region"),
        "max_false": int(max(r["false_regions"] for r in per_image)),
    }


def _none_if_nan(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def evaluate_samples(
    detector: Any,
    samples: Iterable[Any],
    *,
    kernels: Sequence[int] = DENSITY_KERNELS,
    thresholds: Sequence[float] = THRESHOLDS,
    default: tuple[int, float] | None = None,
    gt: GroundTruthMode = "flag",
    total: int | None = None,
    progress: Progress | None = None,
    on_scored: ScoredHook | None = None,
    mask_source: EvalMaskSource = "given",
) -> dict[str, Any]:
    """Evaluate a detector on samples; see the module docstring for the protocol.

    Args:
        detector: a `LocalDetector` (or anything with ``score(image, rail_mask)`` returning a
            ScoreResult and a ``card``), or an object with ``score_sample(sample)`` such as
            `PrecomputedScores`.
        samples: `core.data.folder.Sample`-like objects (name, image, rail_mask, obstacle_mask,
            has_obstacle, box).
        kernels: K_d grid (odd px).
        thresholds: θ grid in [0, 1).
        default: (K_d, θ) for `f1_default` and `per_image`; None -> the detector card's
            ``localise`` setting (11, 0.95 without one).
        gt: ground-truth rule, "flag" or "seed".
        total: number of samples, for progress.
        progress: progress(done, total) after each image.
        on_scored: on_scored(sample, anomaly_map, eval_mask) after each image is scored, for
            callers that need more from the maps than this report (`core.robustness`) without
            scoring every image a second time.
        mask_source: "given": the detector looks inside each sample's own rail mask; "proposed":
            inside the mask the rail-mask network proposes for the image (the app's default for
            a photo without a mask), so a proposer's misses and spills count. Pixel metrics stay
            over the sample's own mask E either way; needs a detector that can score an image
            without a mask, and gt="flag". "generous": inside the seed's generous proposal
            (P(rail) >= 0.1; needs a detector with ``propose``), to compare the two.

    Returns:
        The report dict (keys in `REQUIRED_KEYS` plus roc, f1_grid, per_image, counts_default,
        regions_default, ...).
    """
    if mask_source not in ("given", *PROPOSED_SOURCES):
        raise ValueError(
            f"mask_source must be 'given', 'proposed' or 'generous', got {mask_source!r}"
        )
    if mask_source in PROPOSED_SOURCES and (gt != "flag" or hasattr(detector, "score_sample")):
        raise ValueError(
            f"mask_source={mask_source!r} needs a detector that scores images (not precomputed "
            "maps) and gt='flag' (the seed rule reads the exact rail mask)"
        )
    if mask_source == "generous" and not callable(getattr(detector, "propose", None)):
        raise ValueError("mask_source='generous' needs a detector with propose(image, generous=)")
    k_default, theta_default = (
        _default_setting(detector)
        if default is None
        else (check_kernel(default[0]), check_threshold(default[1]))
    )
    requested_k = tuple(sorted({check_kernel(k) for k in kernels}))
    requested_t = tuple(sorted({check_threshold(t) for t in thresholds}))
    counter = LocalisationCounter(requested_k + (k_default,), requested_t + (theta_default,), gt=gt)
    i_default = counter.kernels.index(k_default)
    j_default = counter.thresholds.index(theta_default)
    histogram = ScoreHistogram()
    per_image: list[dict[str, Any]] = []
    done = 0
    for scored in _scored_samples(detector, samples, mask_source):
        sample, scores, eval_mask = scored.sample, scored.scores, scored.eval_mask
        if on_scored is not None:
            on_scored(sample, scores, eval_mask)
        obstacle = sample.obstacle_mask
        decision = counter.update(
            scores,
            scored.detection_mask,
            density_of=scored.density_of,
            has_obstacle=bool(sample.has_obstacle),
            box=sample.box,
            obstacle_mask=obstacle,
        )
        positive = bool(decision.has_obstacle[i_default])
        if positive and obstacle is not None:
            histogram.update(scores, np.asarray(obstacle) != 0, eval_mask)
        sweep = decision.sweeps[i_default]
        found = bool(decision.found[i_default, j_default])
        box = sample.box if positive else None
        regions = scored.localise(k_default, theta_default).regions
        false = false_regions(regions, box)
        record = {
            "name": sample.name,
            "has_obstacle": positive,
            "found": found,
            "correct": bool(decision.correct[i_default, j_default]),
            "max_density": float(sweep.max_density),
            "centroid_xy": sweep.centroid_xy[j_default].tolist() if found else None,
            # Each connected region of ρ > θ is a box on the driver's screen.
            "regions": len(regions),
            "false_regions": len(false),
            "hit_region": len(false) < len(regions),
            "false_boxes": [list(r.box) for r in false],
        }
        if mask_source in PROPOSED_SOURCES:
            record["mask_iou"] = mask_iou(scored.detection_mask, eval_mask)
        per_image.append(record)
        done += 1
        if progress is not None:
            progress(done, total if total is not None else done)
    if done == 0:
        raise ValueError("no images to evaluate")

    grid = counter.f1_grid()
    rows = [counter.kernels.index(k) for k in requested_k]
    cols = [counter.thresholds.index(t) for t in requested_t]
    sub = grid[np.ix_(rows, cols)]
    flagged = counter.clean_flagged_grid()[np.ix_(rows, cols)]
    bi, bj = np.unravel_index(int(np.argmax(sub)), sub.shape)  # first max: smallest K_d, then θ
    counts_default: Counts = counter.counts(k_default, theta_default)

    auroc = ap = fpr95 = None
    roc = {"fpr": [], "tpr": []}
    if histogram.n_positive and histogram.n_negative:
        auroc, ap = pixel_auroc(histogram), average_precision(histogram)
        fpr95 = fpr_at_tpr(histogram, 0.95)
        roc = downsample_roc(roc_curve(histogram))
    return {
        "auroc": _none_if_nan(auroc),
        "ap": _none_if_nan(ap),
        "fpr95": _none_if_nan(fpr95),
        "f1_best": float(sub[bi, bj]),
        "k_best": int(requested_k[bi]),
        "theta_best": float(requested_t[bj]),
        "f1_default": float(f1(counts_default)),
        "k": int(k_default),
        "theta": float(theta_default),
        "n": int(counter.n_images),
        "n_pos": int(counter.n_positive[i_default]),
        "roc": roc,
        "f1_grid": {
            "kernels": list(requested_k),
            "thresholds": list(requested_t),
            "f1": [[round(float(v), 6) for v in row] for row in sub],
            # Fraction of obstacle-free images with a detection (None: no such image).
            "clean_flagged": [
                [None if np.isnan(v) else round(float(v), 6) for v in row] for row in flagged
            ],
        },
        "counts_default": counts_default.to_json(),
        "precision_default": precision_of(counts_default),
        "recall_default": recall_of(counts_default),
        "gt": gt,
        "n_pos_per_kernel": {
            str(k): int(counter.n_positive[counter.kernels.index(k)]) for k in requested_k
        },
        "pixels": {
            "images": int(histogram.images),
            "obstacle": histogram.n_positive,
            "rail": histogram.n_negative,
        },
        "regions_default": _region_summary(per_image),
        "mask_source": mask_source,
        "mask_iou": _mean_iou(per_image) if mask_source in PROPOSED_SOURCES else None,
        "per_image": per_image,
        "weights": str(getattr(detector, "name", "") or ""),
        "data": "",
    }


def _mean_iou(per_image: Sequence[dict[str, Any]]) -> float | None:
    values = [r["mask_iou"] for r in per_image if r.get("mask_iou") is not None]
    return float(np.mean(values)) if values else None


def evaluate_folder(
    detector: Any,
    data_dir: str | os.PathLike,
    *,
    kernels: Sequence[int] = DENSITY_KERNELS,
    thresholds: Sequence[float] = THRESHOLDS,
    default: tuple[int, float] | None = None,
    gt: GroundTruthMode = "flag",
    progress: Progress | None = None,
    mask_source: EvalMaskSource = "given",
) -> dict[str, Any]:
    """Evaluate a detector on a folder-format set (NAME.png, NAME_mask.png, NAME.txt, ...).

    See `evaluate_samples` for the arguments and the report. A folder of full frames (e.g.
    ``python -m core data synth --obstacles 0.5``) is evaluated the way the app detects on a
    photo: in crops along the track, inside the given or the proposed rail mask.
    """
    from core.data.folder import FolderDataset

    dataset = FolderDataset(data_dir)
    try:
        total = len(dataset)
    except TypeError:
        total = None
    report = evaluate_samples(
        detector,
        dataset,
        kernels=kernels,
        thresholds=thresholds,
        default=default,
        gt=gt,
        total=total,
        progress=progress,
        mask_source=mask_source,
    )
    report["data"] = str(data_dir)
    index = _fishy_index(Path(data_dir))
    if index:
        breakdown = hits_by_obstacle(report["per_image"], index)
        if breakdown["group"]:
            report["by_obstacle"] = breakdown
    return report


def hits_by_obstacle(
    per_image: Sequence[dict[str, Any]], index: Sequence[dict[str, Any]]
) -> dict[str, dict[str, dict[str, int]]]:
    """Obstacle crops found (TP at the default setting) per FishyRails group and category.

    Args:
        per_image: a report's ``per_image`` entries (``name``, ``has_obstacle``, ``correct``).
        index: FishyRails ``index.json`` records (``fishy`` = the obstacle crop's name, ``group``,
            ``category``); records without them, and images without a record, are left out.

    Returns:
        ``{"group": {name: {"n": crops, "found": hits}}, "category": {...}}``, names sorted.
    """
    records = {
        r["fishy"]: r
        for r in index
        if isinstance(r, dict) and isinstance(r.get("fishy"), str) and "category" in r
    }
    counts: dict[str, dict[str, dict[str, int]]] = {"group": {}, "category": {}}
    for entry in per_image:
        record = records.get(entry["name"])
        if record is None or not entry["has_obstacle"]:
            continue
        for level in ("group", "category"):
            key = str(record.get(level, "?"))
            cell = counts[level].setdefault(key, {"n": 0, "found": 0})
            cell["n"] += 1
            cell["found"] += int(bool(entry["correct"]))
    return {level: dict(sorted(cells.items())) for level, cells in counts.items()}


def _fishy_index(data_dir: Path) -> list[dict[str, Any]] | None:
    """The folder's FishyRails index.json records, or None when absent or not a record list."""
    import json

    path = data_dir / "index.json"
    if not path.is_file():
        return None
    try:
        records = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None  # an optional extra: a broken index must not cost the evaluation
    return records if isinstance(records, list) else None


# The figures a weights card keeps of an evaluation report (validation, a line's held-out frames).
CARD_METRIC_KEYS = ("auroc", "ap", "fpr95", "f1_best", "k_best", "theta_best", "n", "n_pos")


def clean_flagged(report: dict[str, Any]) -> float | None:
    """Fraction of the report's obstacle-free images with a detection at its default (K_d, θ).

    None when the report has no obstacle-free image.
    """
    clean = [p["found"] for p in report["per_image"] if not p["has_obstacle"]]
    return sum(clean) / len(clean) if clean else None


def card_grid(card: dict[str, Any] | None) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """The (K_d, θ) grid a card's default was chosen on: its recipe's ``[eval]`` grid.

    A report on that grid keeps the default inside its ``f1_grid`` (local_rf21's θ = 0.97 lies
    beyond the paper's 0.95), and its F1_best is taken over the same settings as the card's.
    A card without one (an untrained model, scores from elsewhere) gets the paper's grid,
    ``DENSITY_KERNELS`` x ``THRESHOLDS``.

    Raises:
        ValueError: a K_d or θ in the card's grid that no detector could use.
    """
    config = (card or {}).get("resolved_config")
    evaluation = config.get("eval") if isinstance(config, dict) else None
    if not isinstance(evaluation, dict):
        return DENSITY_KERNELS, THRESHOLDS
    kernels = evaluation.get("kernels") or DENSITY_KERNELS
    thresholds = evaluation.get("thresholds") or THRESHOLDS
    return (
        tuple(check_kernel(k) for k in kernels),
        tuple(check_threshold(float(t)) for t in thresholds),
    )


def best_setting(report: dict[str, Any]) -> tuple[int, float]:
    """(K_d, θ) maximising F1 in a report (ties: smallest K_d, then smallest θ)."""
    return int(report["k_best"]), float(report["theta_best"])


# A held-out set of a few dozen crops cannot rank (K, θ) settings closer than this in F1.
SETTING_TOLERANCE = 0.02
# The shipped (K, θ) must be shown (95 % confidence) to flag at most this share of obstacle-free
# crops (`pick_setting`): issue #13's limit under the battery (<= 15 % on real frames).
CLEAN_FLAG_TARGET = 0.12


def grid_at(report: dict[str, Any], kernel: int, theta: float) -> dict[str, float | None]:
    """F1 and the share of clean crops flagged at one (K_d, θ) of a report's ``f1_grid``.

    Raises:
        ValueError: the setting is not on the grid.
    """
    grid = report["f1_grid"]
    i, j = list(grid["kernels"]).index(kernel), list(grid["thresholds"]).index(theta)
    rates = grid.get("clean_flagged")
    return {"f1": float(grid["f1"][i][j]), "clean_flagged": None if rates is None else rates[i][j]}


# The set an adapted detector's default is chosen on (`core.adapt`), as its card names it.
LINE_HOLDOUT_SET = "the line's held-out frames"


def bounded_record(where: str, at_pick: dict[str, float | None]) -> dict[str, Any]:
    """A card's ``localise.pick`` for a default chosen by `pick_setting` on one set.

    Args:
        where: the set, in words (``"the validation set"``, `LINE_HOLDOUT_SET`).
        at_pick: F1 and the share of clean crops flagged there at the chosen setting (`grid_at`).
    """
    return {"rule": "bounded", "set": where, "flag_target": CLEAN_FLAG_TARGET, **at_pick}


def describe_default(card: dict[str, Any]) -> str:
    """How a card's default (K_d, θ) was chosen, in words (from its ``localise.pick`` record).

    Cards without the record chose the validation F1 arg-max, except adapted ones (``adapt`` in
    the card), which have chosen like ``bounded`` on the line's held-out frames since the
    nineteenth session.
    """
    pick = (card.get("localise") or {}).get("pick") or {}
    if not pick and card.get("adapt"):
        pick = {"rule": "bounded", "set": LINE_HOLDOUT_SET}
    rule = pick.get("rule")
    if rule == "bounded":
        where = pick.get("set", "the validation set")
        return (
            f"the most cautious setting within {SETTING_TOLERANCE} of the best F1 on {where}, of "
            f"those shown to flag at most {pick.get('flag_target', CLEAN_FLAG_TARGET):.0%} of "
            "its clean crops"
        )
    if rule == "robust":
        at_pick = (pick.get("at_pick") or {}).items()
        flagged = {k: v["clean_flagged"] for k, v in at_pick if v["clean_flagged"] is not None}
        worst = max(flagged, key=flagged.get) if flagged else None
        text = (
            f"the most cautious setting within {SETTING_TOLERANCE} of the best F1, averaged over "
            f"the validation set unchanged and under {len(pick.get('corruptions', []))} "
            f"corruptions of the battery, of those shown to flag at most "
            f"{pick.get('flag_target', CLEAN_FLAG_TARGET):.0%} of its clean crops pooled over "
            "all of them"
        )
        if worst is not None:
            text += f" (most flagged: {flagged[worst]:.0%}, under {worst})"
        return text
    return "the best F1 on the validation set"


def _clean_count(report: dict[str, Any]) -> int:
    # Robustness entries say it; an evaluate report has n - n_pos clean crops under gt="flag"
    # (the rule every caller of pick_setting uses).
    if report.get("n_clean") is not None:
        return int(report["n_clean"])
    return int(report.get("n", 0)) - int(report.get("n_pos", 0))


def pick_setting(
    reports: dict[str, Any] | Sequence[dict[str, Any]],
    tolerance: float = SETTING_TOLERANCE,
    flag_target: float | None = CLEAN_FLAG_TARGET,
) -> tuple[int, float]:
    """The (K_d, θ) to ship: the best F1 whose false alarms are shown to stay in bound, cautiously.

    `reports` is one report (a validation set, a line's held-out frames) or several over one
    (K_d, θ) grid: the same set unchanged and under each corruption of the battery
    (`core.robustness.robust_setting`), so that the setting is chosen for the cameras, light and
    weather the battery stands for, not only for the set's own look.

    1. Candidates: the settings at which the share of obstacle-free crops flagged, pooled over
       the reports (every corrupted copy of a clean crop counts as one more clean crop), is
       shown with 95 % confidence to be at most `flag_target` (one-sided Clopper-Pearson bound
       on the pooled count, `core.metrics.localisation.rate_upper_bound`). When no setting shows
       that (too few clean crops: 0 of 20 flagged still bounds at 14 %), the settings with the
       lowest bound. Every setting when `flag_target` is None or no report has a clean crop.
    2. Of the candidates whose F1, averaged over the reports, is at least their best minus
       `tolerance`: the highest threshold θ, then the largest kernel K_d. A set of a few hundred
       crops cannot tell those settings apart, and of equals the one raising fewer alarms is the
       one to ship.

    Why a bound and not the rate seen: the held-out frames are few and from the adaptation's own
    line. For the ensemble adapted on the stand-in line, the setting with the best held-out F1
    flagged 7 % of those frames' clean crops and 23 % of the test frames' (docs/BENCHMARKS.md,
    nineteenth session). Why pooled and not under every corruption: demanding the bound under
    the worst corruption drove `local_rf21` to θ = 0.99 and cost 0.16-0.29 F1 on every test set
    (docs/BENCHMARKS.md, twentieth session).

    Args:
        reports: `core.evaluate` reports or robustness entries, each with ``f1_grid`` (``f1``,
            ``clean_flagged``, the same ``kernels`` and ``thresholds``) and ``n`` / ``n_pos``
            (or ``n_clean``).
        tolerance: F1 below the best still counted as equal.
        flag_target: largest share of clean crops a shipped setting may flag.

    Raises:
        ValueError: no report, or reports over different grids.
    """
    from core.metrics.localisation import rate_upper_bound

    reports = [reports] if isinstance(reports, dict) else list(reports)
    if not reports:
        raise ValueError("pick_setting needs at least one report")
    grid = reports[0]["f1_grid"]
    axes = (list(grid["kernels"]), list(grid["thresholds"]))
    if any(
        (list(r["f1_grid"]["kernels"]), list(r["f1_grid"]["thresholds"])) != axes for r in reports
    ):
        raise ValueError("pick_setting: the reports' (K_d, θ) grids differ")
    f1_mean = np.mean([np.asarray(r["f1_grid"]["f1"], dtype=np.float64) for r in reports], axis=0)
    flagged = np.zeros_like(f1_mean)
    n_clean = 0
    for report in reports:
        rates = report["f1_grid"].get("clean_flagged")
        clean = _clean_count(report)
        if rates is not None and clean > 0:
            flagged += np.rint(np.asarray(rates, dtype=np.float64) * clean)
            n_clean += clean
    allowed = np.ones_like(f1_mean, dtype=bool)
    if flag_target is not None and n_clean > 0:
        bound = rate_upper_bound(flagged, n_clean)
        allowed = bound <= flag_target
        if not allowed.any():
            allowed = bound == bound.min()
    best = float(f1_mean[allowed].max())
    near = [
        (float(theta), int(kernel))
        for i, kernel in enumerate(axes[0])
        for j, theta in enumerate(axes[1])
        if allowed[i, j] and f1_mean[i, j] >= best - tolerance
    ]
    theta, kernel = max(near)
    return kernel, theta
