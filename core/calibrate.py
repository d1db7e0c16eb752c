"""Calibrate a detector to a camera: move its BatchNorm statistics to unlabelled footage.

A local network normalises every layer with feature statistics learnt on the embedded world.
Footage from another camera (darker, hazier, another white balance or contrast) shifts those
statistics before any content differs, and the shifted features read as "not railway" along clean
track. Calibration measures, for every BatchNorm layer, the per-channel mean and variance of its
input on reference crops of the world and on target crops of the footage, and moves the layer's
running statistics so that the footage's features are normalised to what the world's were
(covariate-shift adaptation of BatchNorm statistics: Li et al. 2016, AdaBN; Schneider et al. 2020).
No labels and no training: two forward passes, seconds on a CPU.

Why a shift and not AdaBN's replacement: the running statistics come from training batches of
64 px windows mixed with non-railway negatives, whose statistics differ from those of 224 px rail
crops; replacing them with any crops' statistics lowers validation even on the world itself
(docs/BENCHMARKS.md, eighth session). A shift between crops of one kind moves only what the
camera changed: reference and target equal give the network back unchanged.

The layers are moved in order, in one forward pass of the target crops: each layer is measured on
what the already moved layers before it produce (`shift_batchnorm`).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_CROPS = 32  # target crops measured (docs/BENCHMARKS.md: 8 hurt, 16 flag more than 32)
MIN_CROPS = 16  # fewer crops give statistics too noisy to move a network by
MAX_CROPS = 64  # the target crops go through the network as one batch
REFERENCE_SEED = 59_000  # the world's reference crops: a seed no training or evaluation set uses
VARIANCE_RATIO = (0.5, 2.0)  # bounds on v_target / v_reference per channel (see shift_batchnorm)
_EPS = 1e-5


def batchnorm_layers(model: Any) -> list[Any]:
    """The BatchNorm layers of `model`, in module order (every PatchClass unit has one)."""
    from torch import nn

    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def _check_crops(crops: np.ndarray, what: str) -> np.ndarray:
    batch = np.asarray(crops)
    if batch.ndim != 4 or batch.shape[3] != 3 or batch.dtype != np.uint8 or len(batch) == 0:
        raise ValueError(f"{what} must be (N, H, W, 3) uint8 with N >= 1, got {batch.shape}")
    if batch.shape[1] % 2 or batch.shape[2] % 2:
        raise ValueError(f"{what} need even sides (the network halves them), got {batch.shape}")
    return batch


def input_statistics(model: Any, crops: np.ndarray, batch_size: int = 16) -> list[tuple[Any, Any]]:
    """Per BatchNorm layer, the per-channel mean and variance of its input over `crops`.

    Args:
        model: a network in eval mode taking ImageNet-normalised (B, 3, H, W) input.
        crops: (N, H, W, 3) uint8 RGB, H and W even.
        batch_size: crops per forward pass (the statistics pool every pixel of every crop).

    Returns:
        [(mean (C,), variance (C,)) float64 tensors] in `batchnorm_layers` order; the variance is
        the population one, as BatchNorm normalises with.
    """
    import torch

    from core.models import preprocess

    batch = _check_crops(crops, "crops")
    layers = batchnorm_layers(model)
    sums: list[list[Any] | None] = [None] * len(layers)

    def measure(index: int):
        def hook(_module, inputs):
            x = inputs[0].double()
            moments = [x.sum((0, 2, 3)), (x * x).sum((0, 2, 3)), x.shape[0] * x[0, 0].numel()]
            previous = sums[index]
            sums[index] = (
                moments
                if previous is None
                else [a + b for a, b in zip(previous, moments, strict=True)]
            )

        return hook

    handles = [layer.register_forward_pre_hook(measure(i)) for i, layer in enumerate(layers)]
    try:
        with torch.inference_mode():
            for start in range(0, len(batch), batch_size):
                model(preprocess(batch[start : start + batch_size]))
    finally:
        for handle in handles:
            handle.remove()
    statistics = []
    for total, squares, count in sums:  # type: ignore[misc]
        mean = total / count
        statistics.append((mean, (squares / count - mean * mean).clamp_min(0.0)))
    return statistics


def shift_batchnorm(
    model: Any,
    reference: np.ndarray | list[tuple[Any, Any]],
    target: np.ndarray,
    *,
    min_crops: int = MIN_CROPS,
) -> Any:
    """A copy of `model` whose BatchNorm statistics moved from `reference` crops to `target`'s.

    For every layer, with m and v the per-channel mean and variance of its input and
    r = v_target / v_reference clipped to `VARIANCE_RATIO`:
    running_var *= r and running_mean = m_target - (m_reference - running_mean) * sqrt(r). The
    target's normalised features then have the per-channel mean and variance the reference's had
    (exactly, where r is not clipped); with r = 1 it is a plain shift by m_target - m_reference.
    The clip keeps a channel that a camera all but silences (a colour difference in a greyscale
    image) from being amplified into noise.

    Args:
        model: a network in eval mode (left unchanged).
        reference: (N, H, W, 3) uint8 crops of the kind the network was trained on (the world),
            or their `input_statistics` through `model`, measured once for many targets.
        target: (M, H', W', 3) uint8 crops of the footage, min_crops <= M <= MAX_CROPS, cut the
            same way.
        min_crops: the fewest target crops accepted (`MIN_CROPS`; tests of the arithmetic use 1).

    Returns:
        The moved copy, in eval mode. Equal reference and target give the same statistics.

    Raises:
        ValueError: bad crop arrays, too few or too many target crops, or a model without
            BatchNorm.
    """
    import torch

    from core.models import preprocess

    target = _check_crops(target, "target crops")
    if len(target) > MAX_CROPS:
        raise ValueError(f"at most {MAX_CROPS} target crops (one batch), got {len(target)}")
    if len(target) < min_crops:
        raise ValueError(
            f"calibration needs at least {min_crops} crops of the footage ({DEFAULT_CROPS} "
            f"recommended), got {len(target)}; give more images, or full frames"
        )
    moved = copy.deepcopy(model).eval()
    layers = batchnorm_layers(moved)
    if not layers:
        raise ValueError("the model has no BatchNorm layer to calibrate")
    source = reference if isinstance(reference, list) else input_statistics(moved, reference)
    if len(source) != len(layers):
        raise ValueError(f"{len(source)} reference statistics for {len(layers)} BatchNorm layers")
    low, high = VARIANCE_RATIO

    def move(index: int):
        def hook(module, inputs):
            x = inputs[0].double()
            mean_ref, var_ref = source[index]
            mean_target = x.mean((0, 2, 3))
            var_target = x.var((0, 2, 3), unbiased=False)
            ratio = ((var_target + _EPS) / (var_ref + _EPS)).clamp(low, high)
            running_mean = module.running_mean.double()
            moved_mean = mean_target - (mean_ref - running_mean) * ratio.sqrt()
            module.running_mean.copy_(moved_mean.to(module.running_mean.dtype))
            module.running_var *= ratio.to(module.running_var.dtype)

        return hook

    handles = [layer.register_forward_pre_hook(move(i)) for i, layer in enumerate(layers)]
    try:
        with torch.inference_mode():
            moved(preprocess(target))
    finally:
        for handle in handles:
            handle.remove()
    return moved


def choose_crops(crops: np.ndarray, n: int = DEFAULT_CROPS) -> np.ndarray:
    """`n` crops spread evenly over `crops` (all of them when there are fewer)."""
    from core.robustness import spread_indices

    return np.asarray(crops)[spread_indices(len(crops), n)]


def _crop_sized(image: np.ndarray, tiling: Any) -> bool:
    """True for an image detection scores whole (`LocalDetector.is_crop_sized`): no mask needed."""
    return max(image.shape[:2]) <= tiling.whole_max_side


def world_reference_crops(
    n: int = DEFAULT_CROPS, seed: int = REFERENCE_SEED, size: int = 224
) -> np.ndarray:
    """`n` obstacle-free crops of the embedded world along its tracks, rendered once and cached.

    Returns:
        (n, size, size, 3) uint8 RGB.
    """
    from core.data.folder import FolderDataset
    from core.data.synth import write_world_crops
    from core.train.data import _is_complete, _mark_complete, cache_dir

    # The cache key holds the world's code too: another world renders other reference crops.
    folder = cache_dir("calibration", {"n": n, "seed": seed, "size": size})
    if not _is_complete(folder):
        write_world_crops(folder, n, seed, out=size)
        _mark_complete(folder, {"n": n, "seed": seed})
    return np.stack([sample.image for sample in FolderDataset(folder)])


def read_footage(
    frames_dir: str | os.PathLike,
    masks_dir: str | os.PathLike | None = None,
    *,
    propose: bool = False,
    limit: int | None = None,
    tiling: Any = None,
) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """The images of a folder, each full frame with its rail mask (crop-sized ones need none).

    A full frame ``NAME.png`` takes ``NAME_mask.png`` (0/1 or 0/255) from `masks_dir` (default:
    the frames' folder), or the rail-mask proposer's when `propose` is set. Images labelled as
    holding an obstacle (a folder-format ``NAME.txt`` with flag 1, or an ``NAME_obstacle.png``
    without a label) are left out: calibration is for obstacle-free footage, and an obstacle's
    features would be normalised away as if the camera had made them (unlabelled targets of which
    half hold an obstacle keep the AUROC gain but find fewer obstacles at the default:
    docs/BENCHMARKS.md, twenty-third session). With `limit`, only that many of the rest, spread
    evenly over the sorted names, are read.

    Returns:
        [(image (H, W, 3) uint8, rail mask (H, W) {0, 1} or None for a crop-sized image)].

    Raises:
        FileNotFoundError: no such folder, no images, or full frames without a mask (named).
        ImageError: an unreadable image or a mask of the wrong size (named).
    """
    from core.detect.tiling import TilingConfig
    from core.io.images import list_images, read_image, read_mask_file
    from core.robustness import spread_indices

    tiling = tiling or TilingConfig()
    folder = Path(frames_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder of frames")
    masks = Path(masks_dir) if masks_dir is not None else folder
    paths = list_images(folder, exclude_suffixes=("_mask.png", "_obstacle.png"))
    if not paths:
        raise FileNotFoundError(f"{folder}: no images (NAME.png, .jpg, ...) found")
    paths = [path for path in paths if not _labelled_obstacle(path)]
    if not paths:
        raise FileNotFoundError(f"{folder}: every image is labelled as holding an obstacle")
    footage, missing = [], []
    for path in (paths[i] for i in spread_indices(len(paths), limit)):
        image = read_image(path)
        if _crop_sized(image, tiling):
            footage.append((image, None))
            continue
        mask_path = masks / f"{path.stem}_mask.png"
        if mask_path.is_file():
            mask = read_mask_file(mask_path, image.shape[:2])
        elif propose:
            from core.detect.railmask import propose_rail_mask

            mask = propose_rail_mask(image)
        else:
            missing.append(path.stem)
            continue
        footage.append((image, (mask > 0).astype(np.uint8)))
    if missing:
        from core.adapt import missing_masks_message

        full_frames = len(missing) + sum(mask is not None for _, mask in footage)
        raise FileNotFoundError(missing_masks_message(missing, full_frames, masks))
    return footage


def _labelled_obstacle(path: Path) -> bool:
    """True when the folder format labels this image as holding an obstacle."""
    label = path.with_name(f"{path.stem}.txt")
    if label.is_file():
        words = label.read_text(encoding="utf-8", errors="replace").split()
        return bool(words) and words[0] == "1"
    return path.with_name(f"{path.stem}_obstacle.png").is_file()


def footage_crops(
    frames: Sequence[tuple[np.ndarray, np.ndarray | None]],
    n: int = DEFAULT_CROPS,
    tiling: Any = None,
) -> np.ndarray:
    """Crops of the footage, cut the way detection cuts them, `n` of them spread evenly.

    Args:
        frames: (image (H, W, 3) uint8, rail mask (H, W) {0, 1} or None) pairs. A crop-sized
            image (`TilingConfig.whole_max_side`) is used whole, resized to the crop side; a
            larger frame needs its rail mask, and gives its crops along every track.
        n: how many crops to keep.
        tiling: `core.detect.tiling.TilingConfig` (default: the detector's default).

    Returns:
        (min(n, available), S, S, 3) uint8 with S = tiling.crop_out.

    Raises:
        ValueError: a full frame without a mask, or no crop at all (masks without track).
    """
    import cv2

    from core.data.crops import cut_crop
    from core.detect.tiling import TilingConfig, crop_boxes_all_tracks

    tiling = tiling or TilingConfig()
    side = tiling.crop_out
    crops = []
    for index, (image, mask) in enumerate(frames):
        if _crop_sized(image, tiling):
            crops.append(cv2.resize(image, (side, side), interpolation=cv2.INTER_AREA))
            continue
        if mask is None:
            raise ValueError(f"frame {index} is a full frame and needs a rail mask to cut crops")
        crops += [cut_crop(image, box.box, side) for box in crop_boxes_all_tracks(mask, tiling)]
    if not crops:
        raise ValueError("no crop could be cut: do the rail masks show the track?")
    return choose_crops(np.stack(crops), n)


class Calibrator:
    """Calibrates one local detector to any number of targets, measuring the world once.

    `calibrate_detector` for one target; the battery calibrates to every corruption in turn, and
    the reference crops' statistics through the base network are the same each time.

    Args:
        detector: a `core.detect.pipeline.LocalDetector` (a PatchClass network or an ensemble),
            not already calibrated.
        reference: crops of the world (default `world_reference_crops()`).

    Raises:
        ValueError: not a local detector, or an already calibrated one.
    """

    def __init__(self, detector: Any, reference: np.ndarray | None = None) -> None:
        from core.detect.pipeline import LocalDetector

        if not isinstance(detector, LocalDetector):
            raise ValueError(
                f"calibration works for local detectors (PatchClass and their ensembles), not "
                f"{type(detector).__name__}"
            )
        if "calibration" in detector.card:
            # Its statistics no longer describe the world, so the world's crops are no reference.
            raise ValueError(
                f"{detector.name or 'these weights'} are already calibrated; calibrate the "
                f"weights they came from ({detector.card.get('calibrated_from') or 'their base'}) "
                "instead"
            )
        reference = world_reference_crops() if reference is None else reference
        self.detector = detector
        self.reference_crops = int(len(reference))
        self.reference = input_statistics(detector.model, reference)

    def calibrate(self, target: np.ndarray, *, source: str = "", min_crops: int = MIN_CROPS):
        """A copy of the detector calibrated to `target` crops (see `calibrate_detector`)."""
        from core.detect.pipeline import LocalDetector

        base = self.detector
        model = shift_batchnorm(base.model, self.reference, target, min_crops=min_crops)
        card = dict(base.card)
        card["calibration"] = {
            "target_crops": int(len(target)),
            "reference_crops": self.reference_crops,
            "source": source,
            "base_sha256": base.card.get("sha256", ""),
        }
        name = f"{base.name}+calibrated" if base.name else "calibrated"
        return LocalDetector(model, card, name=name, tiling=base.tiling, device=base.device)


def calibrate_detector(
    detector: Any,
    target: np.ndarray,
    reference: np.ndarray | None = None,
    *,
    source: str = "",
    min_crops: int = MIN_CROPS,
) -> Any:
    """A copy of a local detector calibrated to `target` crops (the detector is left unchanged).

    Args:
        detector: a `core.detect.pipeline.LocalDetector` (a PatchClass network or an ensemble).
        target: (M, H, W, 3) uint8 crops of the footage, MIN_CROPS <= M <= MAX_CROPS
            (`footage_crops`).
        reference: crops of the world (default `world_reference_crops()`).
        source: where the target crops came from, for the card.
        min_crops: the fewest target crops accepted (`shift_batchnorm`).

    Returns:
        A `LocalDetector` with the moved network; its card gains ``calibration``
        ({"target_crops", "reference_crops", "source", "base_sha256"}).

    Raises:
        ValueError: not a local detector, an already calibrated one, or bad target crops.
    """
    calibrator = Calibrator(detector, reference)
    return calibrator.calibrate(target, source=source, min_crops=min_crops)


def save_calibrated(detector: Any, out: str | os.PathLike) -> Path:
    """Write a calibrated detector's weights and card (``--weights PATH`` then loads them).

    The card is the base's with ``calibration`` and ``calibrated_from`` added and the base's
    ``metrics`` renamed ``base_metrics`` (not measured on the calibrated network).
    """
    from core.io.weights import save_weights

    card = {k: v for k, v in detector.card.items() if k not in ("sha256", "created", "name")}
    card["calibrated_from"] = detector.card.get("name", "")
    # The base's validation figures were measured on the base network, not on this one: kept,
    # but under a name that says so. The default (K, θ) stays the base's.
    if "metrics" in card:
        card["base_metrics"] = card.pop("metrics")
    return save_weights(detector.model, card, out)


def calibrate_photos(
    photos: Sequence[tuple[str, bytes]],
    base: str,
    out: str | os.PathLike,
    *,
    crops: int = DEFAULT_CROPS,
) -> Path:
    """Calibrate `base` to a handful of uploaded photos and save the result (the app's quick path).

    Full frames get the rail-mask proposer's mask to cut their crops along the track; crop-sized
    photos are used whole. Every photo is decoded first, so a bad one saves nothing.

    Args:
        photos: (file name, bytes) pairs of obstacle-free photos from one camera.
        base: local weights to calibrate (a name or a path).
        out: the weights to write (``.safetensors``).
        crops: crops to measure (`footage_crops`); at least `MIN_CROPS` must come out.

    Returns:
        The path written; its card's ``calibration`` says what was used.

    Raises:
        ValueError: photos giving fewer than `MIN_CROPS` crops, or weights that are not a local
            detector.
        ImageError: a photo that cannot be decoded (named).
    """
    from core.adapt import decode_uploads
    from core.detect.railmask import propose_rail_mask
    from core.detect.reconstruction import detector_from_weights

    images = decode_uploads(list(photos))
    detector = detector_from_weights(base)
    footage = [
        (image, None if _crop_sized(image, detector.tiling) else propose_rail_mask(image))
        for image in images
    ]
    source = f"{len(photos)} uploaded photos"
    calibrated = calibrate_detector(detector, footage_crops(footage, crops), source=source)
    return save_calibrated(calibrated, out)
