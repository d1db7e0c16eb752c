"""Robustness battery: a fixed, seeded list of image corruptions and the metrics under each one.

Real cameras differ from the embedded world in white balance, exposure, sharpness, compression and
weather (issue 13). The battery applies each corruption of `CORRUPTIONS` to every image of a set and
evaluates the detector on the corrupted set through the same code as ``python -m core evaluate``
(`core.evaluate.evaluate_samples`), so "none" reproduces the evaluate report exactly.

Only the image is corrupted: the rail mask, the obstacle mask and the labels stay as they are, so a
change in a metric is the detector's reaction to the look of the image alone.

A corruption is a plain function ``(image (H, W, 3) uint8 RGB, rng) -> (H, W, 3) uint8``. The
random ones (noise, rain) draw only from the generator they are given, which the battery seeds per
(seed, corruption name, image index) (`corruption_rng`): a corrupted image does not depend on which
other corruptions or images a run includes, and adding a corruption to the list changes no other.
"""

from __future__ import annotations

import functools
import math
import os
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from core.detect.localise import DENSITY_KERNELS, THRESHOLDS
from core.world import effects

CorruptionFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]
Progress = Callable[[int, int], None]
# on_result(corruption name, that corruption's entry of the report), as soon as it is done.
ResultHook = Callable[[str, dict[str, Any]], None]
RailProbability = Callable[[np.ndarray], np.ndarray]

RAIN_FRAME_FACTOR = 4  # a 224 crop is about a quarter of a frame's height
LOCAL_KEYS = ("auroc", "f1_best", "f1_default", "clean_flagged", "clean_rail_score")
RAILMASK_KEYS = ("iou",)


@dataclass(frozen=True, slots=True)
class Corruption:
    """One named corruption of the battery.

    Attributes:
        name: identifier used on the command line and as the report key (no commas).
        description: one line stating the parameters.
        apply: ``apply(image, rng) -> image``, (H, W, 3) uint8 RGB in and out; deterministic given
            the generator's state.
    """

    name: str
    description: str
    apply: CorruptionFn

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Corrupt a copy of `image` (never changed in place).

        Shapes:
            image: (H, W, 3) uint8 RGB -> (H, W, 3) uint8 RGB.

        Raises:
            ValueError: `image` is not (H, W, 3) uint8.
        """
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"corruption {self.name!r} needs an (H, W, 3) uint8 RGB image, got shape "
                f"{image.shape} dtype {image.dtype}"
            )
        out = self.apply(image, rng)
        if out.shape != image.shape or out.dtype != np.uint8:  # a bug here, not the user's input
            raise RuntimeError(f"corruption {self.name!r} returned {out.shape} {out.dtype}")
        return out


# -- the corruptions (plain functions; the parameters are bound in CORRUPTIONS) -----------------


def identity(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """An unchanged copy (the battery's reference row)."""
    return image.copy()


def white_balance(
    image: np.ndarray, rng: np.random.Generator, *, gains: tuple[float, float, float]
) -> np.ndarray:
    """Multiply R, G, B by `gains` (a camera's white-balance error), clipped to 255."""
    return effects.colour_cast(image, gains)


def rotate_hue(image: np.ndarray, rng: np.random.Generator, *, degrees: float) -> np.ndarray:
    """Rotate the HSV hue by `degrees`, keeping HSV saturation and value."""
    import cv2

    # Float HSV (H in [0, 360)); cv2's uint8 HSV keeps hue in 2-degree steps only.
    hsv = cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV)
    hsv[..., 0] = np.mod(hsv[..., 0] + degrees, 360.0)
    return effects.to_uint8(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB))


def greyscale(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rec. 601 luma in all three channels (R == G == B)."""
    return effects.colour_cast(image, (1.0, 1.0, 1.0), saturation=0.0)


def scale_saturation(image: np.ndarray, rng: np.random.Generator, *, factor: float) -> np.ndarray:
    """Scale each pixel's distance from its luma by `factor` (< 1 duller, > 1 more vivid)."""
    return effects.colour_cast(image, (1.0, 1.0, 1.0), saturation=factor)


def apply_gamma(image: np.ndarray, rng: np.random.Generator, *, gamma: float) -> np.ndarray:
    """Raise [0, 1] values to `gamma` (< 1 lifts the mid-tones, > 1 darkens them; 0 and 1 stay)."""
    return effects.exposure_gamma(image, gamma=gamma)


def scale_exposure(image: np.ndarray, rng: np.random.Generator, *, exposure: float) -> np.ndarray:
    """Multiply every channel by `exposure`, clipped to 255 (over- or under-exposure)."""
    return effects.exposure_gamma(image, exposure=exposure)


def haze(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    amount: float,
    colour: tuple[float, float, float],
) -> np.ndarray:
    """Blend `amount` of a flat haze colour over the whole image (lifts black, lowers contrast)."""
    if not 0.0 <= amount < 1.0:
        raise ValueError(f"haze amount must lie in [0, 1), got {amount}")
    # A crop has no depth map: one depth of 1 m with density -ln(1 - amount) gives a uniform
    # transmission of 1 - amount through the world's own Beer-Lambert fog.
    depth_m = np.ones(image.shape[:2], np.float32)
    return effects.fog(image, depth_m, -math.log(1.0 - amount), colour)


def low_light(
    image: np.ndarray, rng: np.random.Generator, *, exposure: float, sigma: float, shot: float
) -> np.ndarray:
    """Under-expose by `exposure`, then add read noise (std `sigma`, 0..255) and shot noise."""
    dark = effects.exposure_gamma(image, exposure=exposure)
    return effects.sensor_noise(dark, rng, sigma=sigma, shot=shot)


def add_noise(image: np.ndarray, rng: np.random.Generator, *, sigma: float) -> np.ndarray:
    """Gaussian sensor noise of std `sigma` in 0..255 units (mostly luminance)."""
    return effects.sensor_noise(image, rng, sigma=sigma)


def jpeg_compress(image: np.ndarray, rng: np.random.Generator, *, quality: int) -> np.ndarray:
    """JPEG encode and decode at `quality` (4:2:0 chroma)."""
    return effects.jpeg(image, quality)


def defocus(image: np.ndarray, rng: np.random.Generator, *, sigma_px: float) -> np.ndarray:
    """Gaussian blur of std `sigma_px` px."""
    return effects.gaussian_blur(image, sigma_px)


def vertical_motion_blur(
    image: np.ndarray, rng: np.random.Generator, *, length_px: float
) -> np.ndarray:
    """Box blur `length_px` px long along the image's columns (the track's direction ahead)."""
    return effects.linear_motion_blur(image, length_px, angle_deg=90.0)


def resample_down_up(image: np.ndarray, rng: np.random.Generator, *, factor: int) -> np.ndarray:
    """Shrink by `factor` (area averaging) and enlarge back (bilinear): detail finer than lost."""
    if factor < 2:
        raise ValueError(f"down-up factor must be >= 2, got {factor}")
    return effects.down_up(image, factor)


def darken_corners(image: np.ndarray, rng: np.random.Generator, *, strength: float) -> np.ndarray:
    """Vignetting over the image itself: gain 1 - strength * r^2, r = 1 at the corners."""
    return effects.vignette(image, strength)


def rain(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    amount: float,
    angle_deg: float,
    frame_factor: int = RAIN_FRAME_FACTOR,
) -> np.ndarray:
    """Translucent light-grey streaks at `angle_deg` from the vertical, density `amount`.

    `amount` is the world's (1 = 1500 streaks per 1920x1080 frame, its heaviest rain). The image
    is treated as the centre window of a frame `frame_factor` times its size, because the world
    draws streak lengths relative to the frame height: drawn for the image itself they would be
    `frame_factor` times shorter than in a crop cut from a frame. The number of streaks per pixel
    stays the world's.
    """
    height, width = image.shape[:2]
    frame = (frame_factor * width, frame_factor * height)
    streaks = effects.make_rain_streaks(int(rng.integers(0, 2**32)), frame, amount, angle_deg)
    offset = ((frame_factor - 1) * width / 2.0, (frame_factor - 1) * height / 2.0)
    x0, y0, x1, y1 = (streaks[:, i] for i in range(4))
    # Only streaks that reach the window are drawn (a sixteenth of them at frame_factor 4).
    near = (
        (np.maximum(x0, x1) >= offset[0] - 1)
        & (np.minimum(x0, x1) <= offset[0] + width + 1)
        & (np.maximum(y0, y1) >= offset[1] - 1)
        & (np.minimum(y0, y1) <= offset[1] + height + 1)
    )
    return effects.rain_streaks(image, streaks[near], offset_xy=offset)


def _gains(gains: tuple[float, float, float]) -> str:
    return "R,G,B x (" + ", ".join(f"{g:g}" for g in gains) + ")"


def _cast(direction: str, strength: str, gains: tuple[float, float, float], note: str = ""):
    name = f"wb_{direction}_{strength}"
    text = f"white balance {_gains(gains)}: {strength} {direction} cast{note}"
    return Corruption(name, text, functools.partial(white_balance, gains=gains))


HAZE_COLOUR = (0.78, 0.8, 0.82)

# Fixed order: the order of the report and of the table. Mild casts are the sizes the issue
# measured on world crops; strong ones roughly double the log gain.
CORRUPTIONS: tuple[Corruption, ...] = (
    Corruption("none", "the image unchanged (reference)", identity),
    _cast("amber", "mild", (1.15, 1.0, 0.85), " (warm light, issue 13)"),
    _cast("amber", "strong", (1.3, 1.0, 0.7)),
    _cast("blue", "mild", (0.85, 1.0, 1.2), " (cold light, issue 13)"),
    _cast("blue", "strong", (0.72, 1.0, 1.4)),
    _cast("green", "mild", (0.9, 1.1, 0.95), " (the cast issue 13 quotes)"),
    _cast("green", "strong", (0.8, 1.2, 0.9)),
    _cast("magenta", "mild", (1.08, 0.88, 1.08)),
    _cast("magenta", "strong", (1.16, 0.76, 1.16)),
    _cast("cyan", "mild", (0.85, 1.05, 1.08)),
    _cast("cyan", "strong", (0.72, 1.1, 1.16)),
    _cast("yellow", "mild", (1.08, 1.06, 0.82)),
    _cast("yellow", "strong", (1.16, 1.12, 0.66)),
    Corruption(
        "hue_plus30",
        "HSV hue rotated by +30 degrees (saturation, value kept)",
        functools.partial(rotate_hue, degrees=30.0),
    ),
    Corruption(
        "hue_minus30",
        "HSV hue rotated by -30 degrees (saturation, value kept)",
        functools.partial(rotate_hue, degrees=-30.0),
    ),
    Corruption("greyscale", "Rec. 601 luma in R, G and B", greyscale),
    Corruption(
        "saturation_down",
        "saturation x 0.4 about the luma",
        functools.partial(scale_saturation, factor=0.4),
    ),
    Corruption(
        "saturation_up",
        "saturation x 1.8 about the luma",
        functools.partial(scale_saturation, factor=1.8),
    ),
    Corruption(
        "gamma_bright",
        "gamma 0.6 on [0, 1] (mid-tones lifted)",
        functools.partial(apply_gamma, gamma=0.6),
    ),
    Corruption(
        "gamma_dark",
        "gamma 1.6 on [0, 1] (mid-tones darkened)",
        functools.partial(apply_gamma, gamma=1.6),
    ),
    Corruption(
        "exposure_down",
        "exposure x 0.6 (under-exposed)",
        functools.partial(scale_exposure, exposure=0.6),
    ),
    Corruption(
        "exposure_up",
        "exposure x 1.5, clipped (over-exposed)",
        functools.partial(scale_exposure, exposure=1.5),
    ),
    Corruption(
        "haze",
        f"35 % blend towards the flat haze colour RGB {HAZE_COLOUR}",
        functools.partial(haze, amount=0.35, colour=HAZE_COLOUR),
    ),
    Corruption(
        "low_light",
        "exposure x 0.3, then read noise sigma 3 and shot noise 0.5 (0..255 units)",
        functools.partial(low_light, exposure=0.3, sigma=3.0, shot=0.5),
    ),
    Corruption(
        "noise",
        "Gaussian sensor noise sigma 8 (0..255 units)",
        functools.partial(add_noise, sigma=8.0),
    ),
    Corruption("jpeg_q40", "JPEG quality 40", functools.partial(jpeg_compress, quality=40)),
    Corruption("jpeg_q20", "JPEG quality 20", functools.partial(jpeg_compress, quality=20)),
    Corruption(
        "gaussian_blur", "Gaussian blur sigma 1.5 px", functools.partial(defocus, sigma_px=1.5)
    ),
    Corruption(
        "motion_blur_vertical",
        "box blur 9 px long along the image's vertical",
        functools.partial(vertical_motion_blur, length_px=9.0),
    ),
    Corruption(
        "downup_2x",
        "shrink 2x (area), enlarge back (bilinear)",
        functools.partial(resample_down_up, factor=2),
    ),
    Corruption(
        "downup_3x",
        "shrink 3x (area), enlarge back (bilinear)",
        functools.partial(resample_down_up, factor=3),
    ),
    Corruption(
        "vignette",
        "gain 1 - 0.6 r^2 (corners at 40 %)",
        functools.partial(darken_corners, strength=0.6),
    ),
    Corruption(
        "rain",
        "rain streaks, amount 2 (twice the world's heaviest), 10 degrees from vertical, "
        "0.06-0.24 x the image height long",
        functools.partial(rain, amount=2.0, angle_deg=10.0),
    ),
)
CORRUPTION_NAMES: tuple[str, ...] = tuple(c.name for c in CORRUPTIONS)


def select_corruptions(names: Sequence[str] | None = None) -> tuple[Corruption, ...]:
    """The corruptions named, in the battery's order (None or empty: all of them).

    Raises:
        ValueError: an unknown name (the message lists the valid ones).
    """
    if not names:
        return CORRUPTIONS
    wanted = [n.strip() for n in names if n.strip()]
    unknown = [n for n in wanted if n not in CORRUPTION_NAMES]
    if unknown:
        raise ValueError(
            f"unknown corruption(s) {', '.join(unknown)}; known: {', '.join(CORRUPTION_NAMES)}"
        )
    return tuple(c for c in CORRUPTIONS if c.name in wanted)


def corruption_rng(seed: int, name: str, index: int) -> np.random.Generator:
    """The generator for corruption `name` of image `index` (index in the whole folder).

    Keyed on the name's CRC-32 rather than its position, so inserting a corruption into the list
    leaves every other one's images unchanged.
    """
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8")), int(index)])


def spread_indices(n: int, limit: int | None) -> list[int]:
    """`limit` indices spread evenly over range(n) (all of them when limit is None or >= n).

    Evenly spread rather than the first ones: a FishyRails folder sorts all clean twins (cNAME)
    before the obstacle crops (fNAME), so its first images are all of one kind.

    Raises:
        ValueError: limit < 1.
    """
    if limit is not None and limit < 1:
        raise ValueError(f"--limit must be >= 1, got {limit}")
    if limit is None or limit >= n:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, limit).round()})


def _corrupted_samples(
    dataset: Any, indices: Sequence[int], corruption: Corruption, seed: int
) -> Iterator[Any]:
    for index in indices:
        sample = dataset[index]
        image = corruption(sample.image, corruption_rng(seed, corruption.name, index))
        yield replace(sample, image=image)


class _CleanRail:
    """Accumulates anomaly scores over the rail pixels of obstacle-free images."""

    def __init__(self) -> None:
        self.total = 0.0
        self.pixels = 0
        self.crop_means: list[float] = []

    def add(self, sample: Any, anomaly_map: np.ndarray, eval_mask: np.ndarray) -> None:
        if sample.has_obstacle or not eval_mask.any():
            return
        rail = np.asarray(anomaly_map, np.float64)[eval_mask]
        self.total += float(rail.sum())
        self.pixels += int(rail.size)
        self.crop_means.append(float(rail.mean()))


def _detector_name(detector: Any) -> str:
    return str(getattr(detector, "name", "") or "")


def robustness_report(
    detector: Any,
    data_dir: str | os.PathLike,
    *,
    corruptions: Sequence[str] | None = None,
    limit: int | None = None,
    seed: int = 0,
    kernels: Sequence[int] = DENSITY_KERNELS,
    thresholds: Sequence[float] = THRESHOLDS,
    progress: Progress | None = None,
    on_result: ResultHook | None = None,
    calibration: np.ndarray | None = None,
) -> dict[str, Any]:
    """Evaluate a local detector on a folder-format set under each corruption.

    Each image is scored once per corruption; the evaluate report and the clean-crop figures
    come from the same anomaly maps (`evaluate_samples(on_scored=...)`).

    With `calibration` crops (of another set), each corruption is first applied to them too and
    the detector is calibrated to the corrupted crops (`core.calibrate.calibrate_detector`, the
    clean crops as the reference): what a camera's unlabelled footage gives back under that
    corruption. The calibration crops are corrupted with their own draws (`corruption_rng` on
    ``NAME:calibration``), never the test images'.

    Args:
        detector: anything `core.evaluate.evaluate_samples` accepts (a `LocalDetector`, ...).
        data_dir: folder-format set (NAME.png, NAME_mask.png, NAME.txt, optional NAME_obstacle.png).
        corruptions: names to run, in the battery's order whatever the order given (None: all).
        limit: use only this many images, spread evenly over the folder (`spread_indices`).
        seed: seed of the random corruptions (`corruption_rng`).
        kernels: K_d grid for f1_best.
        thresholds: θ grid for f1_best.
        progress: progress(done, total) after each image, counted over all corruptions.
        on_result: on_result(name, entry) after each corruption (the CLI prints table rows).
        calibration: (N, H, W, 3) uint8 clean crops to calibrate on per corruption, N <=
            `core.calibrate.MAX_CROPS` (the caller chooses N; the CLI asks for at least
            `core.calibrate.MIN_CROPS`); None: the detector as it is.

    Returns:
        ``{"weights", "data", "seed", "n", "k", "theta", "descriptions": {name: text},
        "corruptions": {name: entry}}``. Each entry holds ``auroc`` (pixel AUROC, None without
        obstacle pixels), ``f1_best`` with ``k_best`` / ``theta_best``, ``f1_default`` (F1 at the
        card's default K_d, θ), ``clean_flagged`` (fraction of obstacle-free images with a
        detection at the default), ``clean_rail_score`` (mean anomaly score over every rail pixel
        of the obstacle-free images pooled; ``clean_rail_score_per_crop``: the mean of per-image
        means), ``ap``, ``fpr95``, ``n``, ``n_pos``, ``n_clean``, ``f1_grid`` (the evaluate
        report's F1 and clean-flagged grids) and ``seconds``. Fractions and scores lie in [0, 1];
        the clean figures are None when the set has no clean image.

    Raises:
        ValueError: an unknown corruption, limit < 1, or a sample without a rail mask.
        ImageError: no such folder, or no images in it.
    """
    from core.data.folder import FolderDataset
    from core.evaluate import clean_flagged, evaluate_samples

    chosen = select_corruptions(corruptions)
    dataset = FolderDataset(data_dir)
    indices = spread_indices(len(dataset), limit)
    total = len(indices) * len(chosen)
    results: dict[str, dict[str, Any]] = {}
    setting: tuple[int, float] | None = None
    calibrator = None
    if calibration is not None:
        from core.calibrate import Calibrator

        calibrator = Calibrator(detector, calibration)  # the clean crops, measured once
    for step, corruption in enumerate(chosen):
        clean = _CleanRail()
        offset = step * len(indices)
        start = time.perf_counter()
        scorer = (
            detector
            if calibrator is None
            else _calibrated(calibrator, calibration, corruption, seed)
        )
        report = evaluate_samples(
            scorer,
            _corrupted_samples(dataset, indices, corruption, seed),
            kernels=kernels,
            thresholds=thresholds,
            total=total,
            progress=None if progress is None else (lambda d, _t, o=offset: progress(o + d, total)),
            on_scored=clean.add,
        )
        setting = (report["k"], report["theta"])
        n_clean = sum(not p["has_obstacle"] for p in report["per_image"])
        entry = {
            "auroc": report["auroc"],
            "f1_best": report["f1_best"],
            "f1_default": report["f1_default"],
            "clean_flagged": clean_flagged(report),
            "clean_rail_score": clean.total / clean.pixels if clean.pixels else None,
            "clean_rail_score_per_crop": (
                float(np.mean(clean.crop_means)) if clean.crop_means else None
            ),
            "k_best": report["k_best"],
            "theta_best": report["theta_best"],
            "ap": report["ap"],
            "fpr95": report["fpr95"],
            "n": report["n"],
            "n_pos": report["n_pos"],
            "n_clean": n_clean,
            # F1 and clean crops flagged at every (K, θ), so a setting can be chosen across
            # corruptions (`core.evaluate.pick_setting`).
            "f1_grid": report["f1_grid"],
            "seconds": round(time.perf_counter() - start, 3),
        }
        results[corruption.name] = entry
        if on_result is not None:
            on_result(corruption.name, entry)
    k, theta = setting if setting is not None else (None, None)
    return {
        "weights": _detector_name(detector),
        "data": os.fspath(data_dir),
        "seed": int(seed),
        "n": len(indices),
        "k": k,
        "theta": theta,
        "descriptions": {c.name: c.description for c in chosen},
        "calibration_crops": None if calibration is None else int(len(calibration)),
        "corruptions": results,
    }


def _calibrated(calibrator: Any, crops: np.ndarray, corruption: Corruption, seed: int) -> Any:
    """The calibrator's detector calibrated to `crops` under `corruption`."""
    name = f"{corruption.name}:calibration"
    target = np.stack(
        [corruption(crop, corruption_rng(seed, name, i)) for i, crop in enumerate(crops)]
    )
    return calibrator.calibrate(target, source=name, min_crops=1)


def robust_setting(
    detector: Any,
    data_dir: str | os.PathLike,
    unchanged: dict[str, Any],
    *,
    corruptions: Sequence[str],
    limit: int | None = None,
    seed: int = 0,
    kernels: Sequence[int] = DENSITY_KERNELS,
    thresholds: Sequence[float] = THRESHOLDS,
    progress: Progress | None = None,
) -> tuple[int, float, dict[str, Any]]:
    """The (K_d, θ) a detector should ship with so that it holds under the battery.

    `core.evaluate.pick_setting` over the set unchanged and the set under each corruption:
    the setting shown to flag at most `CLEAN_FLAG_TARGET` of the clean crops pooled over all of
    them, then the most cautious within `SETTING_TOLERANCE` of the best F1 averaged over them. A
    validation set of the training world underestimates the false alarms of footage that looks
    different; the battery's casts, exposures and weather stand in for that difference.

    Args:
        detector: as for `robustness_report`.
        data_dir: the folder-format set (a recipe's validation set).
        unchanged: the `core.evaluate` report of the whole set unchanged, over the same grid.
        corruptions: battery names (empty: the whole battery; "none" is `unchanged`).
        limit: images of the set the corrupted runs use (`spread_indices`; None = all).
        seed: seed of the random corruptions.
        kernels: K_d grid, the one `unchanged` was made with.
        thresholds: θ grid, the one `unchanged` was made with.
        progress: progress(done, total) over the corrupted runs.

    Returns:
        (K_d, θ, record): the record (JSON-ready, for the card) names the rule, the corruptions,
        the images used and, per corruption, F1 and the share of clean crops flagged at the
        chosen setting.
    """
    from core.evaluate import CLEAN_FLAG_TARGET, SETTING_TOLERANCE, grid_at, pick_setting

    names = [c.name for c in select_corruptions(corruptions) if c.name != "none"]
    entries: dict[str, dict[str, Any]] = {"none": unchanged}
    n_corrupted = 0
    if names:
        report = robustness_report(
            detector,
            data_dir,
            corruptions=names,
            limit=limit,
            seed=seed,
            kernels=kernels,
            thresholds=thresholds,
            progress=progress,
        )
        entries.update(report["corruptions"])
        n_corrupted = report["n"]
    kernel, theta = pick_setting(list(entries.values()), SETTING_TOLERANCE, CLEAN_FLAG_TARGET)
    at_pick = {name: grid_at(entry, kernel, theta) for name, entry in entries.items()}
    record = {
        "rule": "robust",
        "flag_target": CLEAN_FLAG_TARGET,
        "tolerance": SETTING_TOLERANCE,
        "corruptions": names,
        "images_unchanged": int(unchanged["n"]),
        "images_corrupted": int(n_corrupted),
        "seed": int(seed),
        "at_pick": at_pick,
    }
    return kernel, theta, record


def _iou(predicted: np.ndarray, target: np.ndarray) -> tuple[float, int, int]:
    """(IoU, intersection, union) of two bool masks; two empty masks agree fully (IoU 1)."""
    inter = int(np.count_nonzero(predicted & target))
    union = int(np.count_nonzero(predicted | target))
    return (inter / union if union else 1.0), inter, union


def railmask_report(
    data_dir: str | os.PathLike,
    *,
    weights: str | os.PathLike = "railmask",
    probability: RailProbability | None = None,
    corruptions: Sequence[str] | None = None,
    limit: int | None = None,
    seed: int = 0,
    threshold: float = 0.5,
    progress: Progress | None = None,
    on_result: ResultHook | None = None,
) -> dict[str, Any]:
    """IoU of the rail-mask proposer's mask against the exact rail mask under each corruption.

    Args:
        data_dir: full frames, NAME.png with the exact NAME_mask.png beside it (as written by
            ``python -m core data synth``); NAME.txt labels are not needed.
        weights: shipped name or ``.safetensors`` path of a ``railmask_unet``.
        probability: P(rail) function ``(H, W, 3) uint8 -> (H, W) float in [0, 1]``; default
            `core.detect.railmask.rail_probability` with `weights` (tests pass a fake).
        corruptions: names to run (None: all), as in `robustness_report`.
        limit: use only this many frames, spread evenly.
        seed: seed of the random corruptions.
        threshold: P(rail) at or above which a pixel is rail (the ``railmask`` command's default).
        progress: progress(done, total) after each frame, counted over all corruptions.
        on_result: on_result(name, entry) after each corruption.

    Returns:
        ``{"weights", "data", "seed", "n", "threshold", "descriptions", "corruptions": {name:
        {"iou": mean per-frame IoU, "iou_min", "iou_pooled" (intersection / union summed over
        frames), "iou_generous" (mean per-frame IoU of the seed's generous mask; `detect` uses the
        0.5 mask with its gaps filled, within 0.001 of "iou" on 120 frames),
        "n", "seconds"}}}``, IoUs in [0, 1].

    Raises:
        ValueError: an unknown corruption, limit < 1, or a bad threshold.
        ImageError: no such folder, no images, or a frame without NAME_mask.png.
    """
    from core.data.folder import FolderDataset
    from core.detect.railmask import mask_from_probability, rail_probability

    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    chosen = select_corruptions(corruptions)
    dataset = FolderDataset(data_dir, require_labels=False)
    indices = spread_indices(len(dataset), limit)
    if probability is None:
        probability = functools.partial(rail_probability, weights=weights)
    total = len(indices) * len(chosen)
    done = 0
    results: dict[str, dict[str, Any]] = {}
    for corruption in chosen:
        start = time.perf_counter()
        ious, generous_ious = [], []
        inter_sum = union_sum = 0
        for sample in _corrupted_samples(dataset, indices, corruption, seed):
            target = np.asarray(sample.rail_mask) != 0
            p_rail = np.asarray(probability(sample.image))
            if p_rail.shape != target.shape:
                raise ValueError(
                    f"{sample.name}: P(rail) has shape {p_rail.shape}, the mask {target.shape}"
                )
            iou, inter, union = _iou(p_rail >= threshold, target)
            generous = mask_from_probability(p_rail, threshold, generous=True) != 0
            ious.append(iou)
            generous_ious.append(_iou(generous, target)[0])
            inter_sum += inter
            union_sum += union
            done += 1
            if progress is not None:
                progress(done, total)
        entry = {
            "iou": float(np.mean(ious)),
            "iou_min": float(np.min(ious)),
            "iou_pooled": inter_sum / union_sum if union_sum else 1.0,
            "iou_generous": float(np.mean(generous_ious)),
            "n": len(ious),
            "seconds": round(time.perf_counter() - start, 3),
        }
        results[corruption.name] = entry
        if on_result is not None:
            on_result(corruption.name, entry)
    return {
        "weights": os.fspath(weights),
        "data": os.fspath(data_dir),
        "seed": int(seed),
        "n": len(indices),
        "threshold": float(threshold),
        "descriptions": {c.name: c.description for c in chosen},
        "corruptions": results,
    }


# -- the table the command prints -----------------------------------------------------------------

_NAME_WIDTH = max(len(n) for n in CORRUPTION_NAMES)


def _fmt(value: float | None, width: int = 6) -> str:
    return f"{'n/a':>{width}}" if value is None else f"{value:>{width}.3f}"


def table_header(kind: str) -> str:
    """Column titles for `table_row` rows; kind "local" or "railmask"."""
    if kind == "railmask":
        return f"{'corruption':<{_NAME_WIDTH}}    IoU  IoU_min  IoU_pooled  IoU_generous"
    return (
        f"{'corruption':<{_NAME_WIDTH}}  AUROC  F1_best (K, θ)      F1_def  clean_flagged"
        "  clean_rail_score"
    )


def table_row(name: str, entry: dict[str, Any]) -> str:
    """One line of the table for a report entry (railmask entries are told by their "iou")."""
    if "iou" in entry:
        return (
            f"{name:<{_NAME_WIDTH}} {_fmt(entry['iou'])} {_fmt(entry['iou_min'], 8)} "
            f"{_fmt(entry['iou_pooled'], 11)} {_fmt(entry['iou_generous'], 13)}"
        )
    setting = f"({entry['k_best']}, {entry['theta_best']:.2f})"
    return (
        f"{name:<{_NAME_WIDTH}} {_fmt(entry['auroc'])}  {_fmt(entry['f1_best'], 7)} "
        f"{setting:<11} {_fmt(entry['f1_default'], 7)} {_fmt(entry['clean_flagged'], 14)} "
        f"{_fmt(entry['clean_rail_score'], 17)}"
    )


def format_table(report: dict[str, Any]) -> str:
    """The whole table of a `robustness_report` or `railmask_report`, one row per corruption."""
    entries = report["corruptions"]
    kind = "railmask" if any("iou" in e for e in entries.values()) else "local"
    return "\n".join([table_header(kind), *(table_row(n, e) for n, e in entries.items())])
