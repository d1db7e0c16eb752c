"""Training batches for PatchClass and the rail-mask proposer, and the data cache behind them.

PatchClass samples follow the seed (spec §4.1), with augmentation added:
- a *positive* is a sub-crop of an obstacle-free rail crop; target 1, loss only inside its rail
  mask;
- a *negative* is a sub-crop of a non-railway image; target 0 inside the rail mask of a paired
  rail crop (the network must call such content "not railway" exactly where rails would be);
- optionally a *pasted* positive: cut-outs of negatives pasted inside a positive, labelled 0 there,
  which teaches the boundary between track and a foreign object within one patch;
- rail crops of a `positives_folder` may carry labelled obstacles (NAME_obstacle.png): those
  pixels keep the loss and get target 0;
- optionally an *object* positive (`data.objects`, `sampling.object_fraction`): a rail crop with a
  procedural obstacle pasted exactly as FishyRails pastes one (seed §1.4: scale from the rail
  distance, brightness matching, zoom and depth blur, noise, soft edges), windowed around it; the
  obstacle's pixels get target 0 wherever they are. These are synthetic anomalies (outlier
  exposure), not part of the paper's method; the bank is drawn from its own seed, and
  `data.objects_groups` can leave groups out so that what is found of them is found unseen.

Generated data (rail crops, the negative pool, rendered frames) is cached under
``.cache/railsight/<hash>/`` in the repository root; the hash covers the data config and the
source of the generators, so a rerun of a recipe reuses it and a changed generator does not.

Every random draw for step i comes from ``np.random.default_rng([seed, i])``: one generator per
step from a seed sequence, so any step's batch can be rebuilt alone (this is what makes resume
exact) while streams of different steps stay independent.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from core.config import (
    AugmentConfig,
    PatchDataConfig,
    PatchSamplingConfig,
    RailMaskDataConfig,
    ReconstructionSamplingConfig,
)
from core.models.railmask import TRAINING_ASPECT
from core.world.colour import apply_gains, greyscale, hue_rotate, random_white_balance_gains
from core.world.effects import down_up, linear_motion_blur

REPO_ROOT = Path(__file__).resolve().parents[2]
CACHE_ROOT = REPO_ROOT / ".cache" / "railsight"
# Bump when the cached layout or the way this module builds it changes.
CACHE_VERSION = 1
# Source files whose changes invalidate cached generated data.
_GENERATOR_SOURCES = ("core/data", "core/world", "core/geometry")

Progress = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class SegmentationBatch:
    """One training batch.

    Attributes:
        images: (B, H, W, 3) uint8 RGB tensor.
        target: (B, H, W) uint8 tensor, 1 = railway / rail, 0 = not.
        loss_mask: (B, H, W) bool tensor, pixels that count in the loss; float32 per-pixel loss
            weights (0 = no loss) instead when ``sampling.object_weight`` != 1.
    """

    images: torch.Tensor
    target: torch.Tensor
    loss_mask: torch.Tensor


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The generator for every draw of training step `step` (see the module docstring)."""
    return np.random.default_rng([seed, step])


# --------------------------------------------------------------------------------------------
# Cache


def generator_fingerprint() -> str:
    """sha256 over the generator sources (data, world, geometry); '' parts that do not exist."""
    digest = hashlib.sha256()
    for folder in _GENERATOR_SOURCES:
        for path in sorted((REPO_ROOT / folder).rglob("*.py")):
            digest.update(str(path.relative_to(REPO_ROOT)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def cache_dir(kind: str, description: dict[str, Any], root: Path | None = None) -> Path:
    """``<root>/<kind>-<hash>`` for a data description (default root ``.cache/railsight``)."""
    payload = json.dumps(
        {
            "kind": kind,
            "version": CACHE_VERSION,
            "data": description,
            "code": generator_fingerprint(),
        },
        sort_keys=True,
    )
    return (root or CACHE_ROOT) / f"{kind}-{hashlib.sha256(payload.encode()).hexdigest()[:16]}"


def _is_complete(folder: Path) -> bool:
    return (folder / "complete.json").is_file()


def _mark_complete(folder: Path, info: dict[str, Any]) -> None:
    from core.io.images import write_text

    write_text(folder / "complete.json", json.dumps(info, indent=2))


# --------------------------------------------------------------------------------------------
# PatchClass data


@dataclass(frozen=True)
class PatchPools:
    """In-memory training material for PatchClass.

    Attributes:
        images: (N, S, S, 3) uint8 rail crops (positives).
        masks: (N, S, S) uint8 labels: 0 no loss, 1 railway, 2 a labelled obstacle on the rails
            (trained as "not railway"; only from a `positives_folder` with obstacle masks).
        negatives: (M, S, S, 3) uint8 non-railway images.
        description: what they are, for the card.
        negative_sources: M source names ("photos", "procedural", "scenes", ...); empty if
            unknown.
        object_images: (K, S, S, 3) uint8 rail crops with a pasted procedural obstacle (K may be
            0).
        object_masks: (K, S, S) uint8 labels: 0 no loss, 1 railway, 2 obstacle (anywhere).
    """

    images: np.ndarray
    masks: np.ndarray
    negatives: np.ndarray
    description: dict[str, Any]
    negative_sources: tuple[str, ...] = ()
    object_images: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 1, 3), np.uint8))
    object_masks: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 1), np.uint8))


def _read_folder_crops(
    folder: Path, size: int, *, whole_obstacles: bool = False, clean_only: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The NAME.png + NAME_mask.png pairs of a folder, resized to `size`.

    Args:
        folder: a folder-format set (NAME.png, NAME_mask.png, optional NAME_obstacle.png).
        size: side the crops are resized to, px.
        whole_obstacles: label an obstacle's pixels off the rails too and read only the crops
            that have one (for pasted synthetic obstacles, which are "not railway" everywhere);
            by default only annotated obstacle pixels inside the rail mask are labelled.
        clean_only: read only the crops without an obstacle (the clean twins of an object folder).

    Returns:
        (N, size, size, 3) uint8 images and (N, size, size) uint8 labels: 0 no loss, 1 railway,
        2 a labelled obstacle (NAME_obstacle.png where present), trained as "not railway".
    """
    import cv2

    from core.data.fishyrails import OBSTACLE_LABEL, RAIL_LABEL
    from core.io.images import list_images, read_image, read_mask

    images, masks = [], []
    for path in list_images(folder, exclude_suffixes=("_mask.png", "_obstacle.png")):
        mask_path = path.with_name(f"{path.stem}_mask.png")
        obstacle_path = path.with_name(f"{path.stem}_obstacle.png")
        has_obstacle = obstacle_path.is_file()
        # Skip before decoding: an object folder holds as many clean twins as object crops.
        if not mask_path.is_file() or (whole_obstacles and not has_obstacle):
            continue
        if clean_only and has_obstacle:
            continue
        image = read_image(path)
        rails = read_mask(mask_path, expected_shape=image.shape[:2]) > 0
        mask = np.where(rails, RAIL_LABEL, 0).astype(np.uint8)
        if has_obstacle:
            obstacle = read_mask(obstacle_path, expected_shape=image.shape[:2]) > 0
            mask[obstacle if whole_obstacles else obstacle & rails] = OBSTACLE_LABEL
        if image.shape[:2] != (size, size):
            image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, (size, size), interpolation=cv2.INTER_NEAREST)
        images.append(image)
        masks.append(mask)
    if not images:
        raise ValueError(f"{folder}: no NAME.png + NAME_mask.png pairs found")
    return np.stack(images), np.stack(masks)


def prepare_patch_pools(
    config: PatchDataConfig, *, root: Path | None = None, progress: Progress | None = None
) -> PatchPools:
    """Generate (or reuse from the cache) rail crops and the negative pool, then load them.

    Uses `core.data.synth.write_world_crops` for positives and
    `core.world.negatives.default_negatives` for negatives.

    Raises:
        ValueError: a configured folder holds no usable images.
    """
    from core.io.images import write_npy, write_text

    folder = cache_dir("patchclass", _patch_data_key(config), root)
    crops_dir = folder / "crops"
    negatives_path = folder / "negatives.npy"
    if not _is_complete(folder):
        folder.mkdir(parents=True, exist_ok=True)
        if progress:
            progress({"phase": "data", "message": f"rendering {config.crops} rail crops"})
        from core.data.parallel import default_workers
        from core.data.synth import write_world_crops
        from core.world.negatives import negative_set

        workers = default_workers()
        write_world_crops(
            crops_dir,
            config.crops,
            config.crops_seed,
            out=config.crop_size,
            max_per_frame=config.crops_per_scene,
            workers=workers,
        )
        if progress:
            progress({"phase": "data", "message": f"drawing {config.negatives} negatives"})
        negatives, sources = negative_set(
            config.negatives_seed,
            config.negatives,
            size=config.crop_size,
            image_folder=config.negatives_folder or None,
            kinds=config.negatives_kinds,
            workers=workers,
        )
        write_npy(negatives_path, negatives)
        write_text(folder / "negative_sources.json", json.dumps(sources) + "\n")
        _mark_complete(folder, _patch_data_key(config))
    images, masks = _read_folder_crops(crops_dir, config.crop_size)
    description = {
        "positives": f"{len(images)} embedded-world rail crops (seed {config.crops_seed})",
        "negatives": f"{config.negatives} default_negatives samples (seed {config.negatives_seed})",
        "cache": str(folder.relative_to(REPO_ROOT)) if folder.is_relative_to(REPO_ROOT) else "",
    }
    if config.positives_folder:
        extra_images, extra_masks = _read_folder_crops(
            Path(config.positives_folder), config.crop_size
        )
        images = np.concatenate([images, extra_images])
        masks = np.concatenate([masks, extra_masks])
        description["extra_positives"] = f"{len(extra_images)} from {config.positives_folder}"
    object_images = np.zeros((0, config.crop_size, config.crop_size, 3), np.uint8)
    object_masks = np.zeros((0, config.crop_size, config.crop_size), np.uint8)
    if config.objects:
        objects_dir = _object_crops(config, root, progress)
        object_images, object_masks = _read_folder_crops(
            objects_dir, config.crop_size, whole_obstacles=True
        )
        groups = ", ".join(config.objects_groups) if config.objects_groups else "all groups"
        description["objects"] = (
            f"{len(object_images)} rail crops with a pasted procedural obstacle ({groups}; "
            f"bank of {config.objects_bank}, seed {config.objects_seed})"
        )
        if config.object_twins:
            twin_images, twin_masks = _read_folder_crops(
                objects_dir, config.crop_size, clean_only=True
            )
            images = np.concatenate([images, twin_images])
            masks = np.concatenate([masks, twin_masks])
            description["object_twins"] = f"{len(twin_images)} clean twins of the object crops"
    negatives = np.load(negatives_path, allow_pickle=False)
    sources_path = folder / "negative_sources.json"
    sources = tuple(json.loads(sources_path.read_text())) if sources_path.is_file() else ()
    counts = {name: sources.count(name) for name in sorted(set(sources))}
    if counts:
        description["negative_sources"] = counts
    pools = PatchPools(
        images=images,
        masks=masks,
        negatives=negatives,
        description=description,
        negative_sources=sources,
        object_images=object_images,
        object_masks=object_masks,
    )
    if config.objects_folder:
        pools = with_folder_objects(pools, Path(config.objects_folder), config.crop_size)
    return pools


def with_folder_objects(pools: PatchPools, folder: Path, size: int) -> PatchPools:
    """`pools` plus a FishyRails folder's crops (``data.objects_folder``, e.g. a line's own).

    Its obstacle crops join the object crops (the obstacle "not railway" everywhere, as for the
    world's pasted obstacles) and its clean crops join the positives.

    Raises:
        ValueError: the folder holds no obstacle crop or no clean crop.
    """
    line_images, line_masks = _read_folder_crops(folder, size, whole_obstacles=True)
    clean_images, clean_masks = _read_folder_crops(folder, size, clean_only=True)
    description = {
        **pools.description,
        "folder_objects": (
            f"{len(line_images)} crops with a pasted obstacle and {len(clean_images)} clean "
            f"crops from {folder}"
        ),
    }
    object_images = (
        np.concatenate([pools.object_images, line_images])
        if len(pools.object_images)
        else line_images
    )
    object_masks = (
        np.concatenate([pools.object_masks, line_masks]) if len(pools.object_masks) else line_masks
    )
    return replace(
        pools,
        images=np.concatenate([pools.images, clean_images]),
        masks=np.concatenate([pools.masks, clean_masks]),
        object_images=object_images,
        object_masks=object_masks,
        description=description,
    )


def object_bank(config: PatchDataConfig):
    """The procedural obstacles of `data.objects`: `objects_bank` cut-outs, `objects_groups` only.

    Raises:
        ValueError: the groups keep no cut-out.
    """
    from core.world.obstacles import ObstacleBank

    drawn = ObstacleBank.procedural(config.objects_seed, config.objects_bank)
    groups = set(config.objects_groups) or set(drawn.groups)
    kept = [obstacle for obstacle in drawn if obstacle.group in groups]
    if not kept:
        raise ValueError(f"data.objects_groups {sorted(groups)} keep none of the cut-outs")
    return ObstacleBank(kept)


def _object_crops(config: PatchDataConfig, root: Path | None, progress: Progress | None) -> Path:
    """The folder of `data.objects` crops, generated on first use.

    They have a cache entry of their own, so changing them does not re-render the positives.
    """
    key = {
        "objects": config.objects,
        "objects_seed": config.objects_seed,
        "objects_bank": config.objects_bank,
        "objects_groups": list(config.objects_groups),
        "crop_size": config.crop_size,
    }
    if config.objects_per_frame != 1:  # only when set, so caches made before it stay valid
        key["objects_per_frame"] = config.objects_per_frame
    if tuple(config.crop_scale) != (1.0, 1.0):  # likewise
        key["crop_scale"] = list(config.crop_scale)
    folder = cache_dir("patchobjects", key, root)
    if not _is_complete(folder):
        from core.data.parallel import default_workers
        from core.data.synth import write_fishy

        if progress:
            progress({"phase": "data", "message": f"pasting {config.objects} obstacles"})
        # World frames from objects_seed + 1: neither the positives' frames nor the bank's seed.
        write_fishy(
            folder / "crops",
            config.objects,
            config.objects_seed + 1,
            out=config.crop_size,
            obstacles_per_frame=config.objects_per_frame,
            bank=object_bank(config),
            workers=default_workers(),
            crop_scale=tuple(config.crop_scale),
        )
        _mark_complete(folder, key)
    return folder / "crops"


def _patch_data_key(config: PatchDataConfig) -> dict[str, Any]:
    # Only what changes the generated files; validation and extra folders are read live.
    key: dict[str, Any] = {
        "crops": config.crops,
        "crops_seed": config.crops_seed,
        "crops_per_scene": config.crops_per_scene,
        "crop_size": config.crop_size,
        "negatives": config.negatives,
        "negatives_seed": config.negatives_seed,
        "negatives_folder": config.negatives_folder,
    }
    if config.negatives_kinds:  # only when set, so caches made before it stay valid
        key["negatives_kinds"] = sorted(config.negatives_kinds)
    return key


# --------------------------------------------------------------------------------------------
# Augmentation (numpy / OpenCV, per sample; a 112 px sample costs well under a millisecond)


def photometric(image: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Colour, gamma, blur, noise and JPEG jitter of one (H, W, 3) uint8 image; returns a copy.

    Order: cast shadows (the scene's light), white balance, hue, greyscale (colour constancy),
    random convolution (texture and colour), brightness / contrast / saturation, gamma, Gaussian
    blur, motion blur, down-up resampling, noise, JPEG.
    """
    import cv2

    x = image.astype(np.float32)
    if config.shadow > 0 and rng.random() < config.shadow:
        bands = random_shadow_bands(rng, *x.shape[:2], config.shadow_depth)
        x = x * shadow_band_gain(*x.shape[:2], bands)[..., None]
    # Colour constancy first, in the camera's (linear-ish) space, as a camera's white balance acts.
    # Each option draws only when it is on, so recipes without it keep their random stream.
    if config.white_balance > 0 and rng.random() < config.white_balance:
        x = apply_gains(x, random_white_balance_gains(rng, config.white_balance_strength))
    if config.hue > 0 and rng.random() < config.hue:
        x = hue_rotate(x, rng.uniform(-config.hue_deg, config.hue_deg))
    if config.greyscale > 0 and rng.random() < config.greyscale:
        x = greyscale(x)
    if config.random_conv > 0 and rng.random() < config.random_conv:
        x = random_convolution(x, rng, config.random_conv_kernels)
    c = config.colour
    if c > 0:
        brightness = rng.uniform(1 - c, 1 + c)
        contrast = rng.uniform(1 - c, 1 + c)
        saturation = rng.uniform(1 - c, 1 + c)
        grey = x.mean(axis=2, keepdims=True)
        x = grey + (x - grey) * saturation
        x = (x - x.mean()) * contrast + x.mean()
        x = x * brightness
    if config.gamma > 0:
        gamma = float(np.exp(rng.uniform(-config.gamma, config.gamma)))
        x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** gamma
    if rng.random() < config.blur:
        x = cv2.GaussianBlur(x, (0, 0), sigmaX=rng.uniform(0.3, config.blur_max))
    if config.motion_blur > 0 and rng.random() < config.motion_blur:
        length = rng.uniform(3.0, config.motion_max)
        x = linear_motion_blur(x, length, rng.uniform(0.0, 180.0))
    if config.resample > 0 and rng.random() < config.resample:
        factor = rng.uniform(1.5, 3.0)
        x = down_up(x, factor, cubic=bool(rng.random() < 0.5))
    if rng.random() < config.noise:
        x = x + rng.normal(0.0, rng.uniform(1.0, 8.0), size=x.shape).astype(np.float32)
    out = np.clip(x + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < config.jpeg:
        ok, encoded = cv2.imencode(
            ".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 91))]
        )
        if ok:
            out = cv2.imdecode(encoded, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)


def photometric_pair(
    pair: np.ndarray, rng: np.random.Generator, config: AugmentConfig
) -> np.ndarray:
    """`photometric` applied alike to an image and its reconstruction: (H, W, 6) uint8 -> copy.

    The two sit side by side through one draw of every jitter, so a colour cast, blur or JPEG
    round trip is the same on both: PatchDiff must learn what differs in content, and a camera's
    look changes image and reconstruction together (the AE reconstructs what it is shown).
    """
    width = pair.shape[1]
    side_by_side = np.concatenate([pair[..., :3], pair[..., 3:]], axis=1)
    jittered = photometric(np.ascontiguousarray(side_by_side), rng, config)
    return np.concatenate([jittered[:, :width], jittered[:, width:]], axis=-1)


def _window(rng: np.random.Generator, mask: np.ndarray, side: int) -> tuple[int, int]:
    """Top-left of a side x side window, centred near a random rail pixel when there is one."""
    height, width = mask.shape
    ys, xs = np.nonzero(mask)
    if len(ys):
        k = int(rng.integers(len(ys)))
        cy = ys[k] + int(rng.integers(-side // 4, side // 4 + 1))
        cx = xs[k] + int(rng.integers(-side // 4, side // 4 + 1))
    else:
        cy, cx = int(rng.integers(height)), int(rng.integers(width))
    top = int(np.clip(cy - side // 2, 0, height - side))
    left = int(np.clip(cx - side // 2, 0, width - side))
    return top, left


def _resize(array: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    import cv2

    if array.shape[0] == size and array.shape[1] == size:
        return array
    mode = (
        cv2.INTER_NEAREST
        if nearest
        else (cv2.INTER_AREA if array.shape[0] > size else cv2.INTER_LINEAR)
    )
    if array.ndim == 3 and array.shape[2] > 4:  # OpenCV resizes at most 4 channels at once
        parts = [array[..., i : i + 3] for i in range(0, array.shape[2], 3)]
        return np.concatenate([_resize(part, size, nearest) for part in parts], axis=-1)
    return cv2.resize(array, (size, size), interpolation=mode)


def shadow_band_gain(
    height: int,
    width: int,
    bands: list[tuple[float, float, float, float, float]],
) -> np.ndarray:
    """(H, W) float32 illumination gain of straight cast shadows (poles, masts, wires, bridges).

    Each band is (angle_deg, offset_px, width_px, penumbra_px, gain): the pixels within
    ``width_px / 2`` of the line through the image centre shifted by ``offset_px`` along its
    normal at ``angle_deg`` (0 = a vertical band) get ``gain`` in (0, 1]; a linear ramp of
    ``penumbra_px`` softens the edge, as a shadow's half-shadow does. Overlapping bands multiply.
    Multiply an image by it (`photometric` does, for ``augment.shadow``).
    """
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    ys -= (height - 1) / 2.0
    xs -= (width - 1) / 2.0
    out = np.ones((height, width), np.float32)
    for angle_deg, offset_px, width_px, penumbra_px, gain in bands:
        if not 0.0 < gain <= 1.0 or width_px <= 0 or penumbra_px < 0:
            band = (angle_deg, offset_px, width_px, penumbra_px, gain)
            raise ValueError(f"bad shadow band {band}: width > 0, penumbra >= 0, gain in (0, 1]")
        angle = math.radians(angle_deg)
        distance = np.abs(xs * math.cos(angle) + ys * math.sin(angle) - offset_px)
        inside = np.clip((width_px / 2.0 - distance) / max(penumbra_px, 1e-3) + 0.5, 0.0, 1.0)
        out *= 1.0 - (1.0 - gain) * inside
    return out


def random_shadow_bands(
    rng: np.random.Generator, height: int, width: int, max_depth: float
) -> list[tuple[float, float, float, float, float]]:
    """1-3 random shadow bands for `shadow_band_gain`.

    Any angle, 3-40 % of the image's longer side wide, a penumbra of 0.5 px up to a quarter of
    the band, gain in [1 - max_depth, 0.85].
    """
    if not 0.15 < max_depth < 1.0:
        raise ValueError(f"max_depth must be in (0.15, 1), got {max_depth}")
    side = float(max(height, width))
    bands = []
    for _ in range(int(rng.integers(1, 4))):
        band_width = side * rng.uniform(0.03, 0.4)
        bands.append(
            (
                float(rng.uniform(0.0, 180.0)),
                float(rng.uniform(-0.5, 0.5) * side),
                float(band_width),
                float(rng.uniform(0.5, max(0.5, band_width / 4.0))),
                float(rng.uniform(1.0 - max_depth, 0.85)),
            )
        )
    return bands


def random_convolution(
    image: np.ndarray, rng: np.random.Generator, kernel_sizes: tuple[int, ...]
) -> np.ndarray:
    """Random-convolution texture and colour jitter (RandConv, Xu et al. ICLR 2021) of one sample.

    A 3 -> 3 channel convolution with a random k x k kernel (k drawn from ``kernel_sizes``,
    weights N(0, 1 / (3 k²)), Kaiming's fan-in scale) filters the image; the result is
    re-standardised to the input's mean and standard deviation over all pixels and channels
    (brightness and contrast kept, the balance between channels not), then mixed with the input
    by a random weight α ~ U(0, 1): ``α · x + (1 - α) · conv(x)``. k = 1 is a random colour
    mixing, k ≥ 3 also redraws local texture (edges sharpened, smoothed or embossed) while the
    layout (where rails, sleepers and the obstacle are) stays put, so labels keep their meaning.
    The point: the network must not lean on the exact textures and palette of the world.

    Args:
        image: (H, W, 3) float32, any scale (0..255 in `photometric`).
        rng: the draws (kernel size, weights, α).
        kernel_sizes: odd kernel sides to draw from, px.

    Returns:
        (H, W, 3) float32, same scale (not clipped).
    """
    import cv2

    k = int(rng.choice(np.asarray(kernel_sizes)))
    weights = rng.normal(0.0, 1.0 / math.sqrt(3 * k * k), size=(3, 3, k, k)).astype(np.float32)
    filtered = np.zeros_like(image, dtype=np.float32)
    for out_channel in range(3):
        for in_channel in range(3):
            filtered[..., out_channel] += cv2.filter2D(
                np.ascontiguousarray(image[..., in_channel], dtype=np.float32),
                -1,
                weights[out_channel, in_channel],
                borderType=cv2.BORDER_REFLECT_101,
            )
    mean, spread = float(image.mean()), float(image.std())
    filtered = (filtered - filtered.mean()) / (float(filtered.std()) + 1e-6) * spread + mean
    alpha = float(rng.uniform(0.0, 1.0))
    return alpha * image.astype(np.float32) + (1.0 - alpha) * filtered


def random_blob(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A random filled shape (ellipse or star-ish polygon) in an (height, width) bool array."""
    import cv2

    canvas = np.zeros((height, width), np.uint8)
    centre = (width / 2, height / 2)
    if rng.random() < 0.4:
        axes = (
            max(1, int(width / 2 * rng.uniform(0.6, 1))),
            max(1, int(height / 2 * rng.uniform(0.6, 1))),
        )
        cv2.ellipse(
            canvas, (int(centre[0]), int(centre[1])), axes, rng.uniform(0, 180), 0, 360, 1, -1
        )
    else:
        n = int(rng.integers(5, 11))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = rng.uniform(0.45, 1.0, n)
        points = np.stack(
            [
                centre[0] + radii * np.cos(angles) * width / 2,
                centre[1] + radii * np.sin(angles) * height / 2,
            ],
            axis=1,
        )
        cv2.fillPoly(canvas, [np.round(points).astype(np.int32)], 1)
    return canvas.astype(bool)


def paste_cutouts(
    image: np.ndarray,
    target: np.ndarray,
    anchor_mask: np.ndarray,
    negatives: np.ndarray,
    rng: np.random.Generator,
    count: int,
    size_range: tuple[float, float],
    label: int | None = 0,
    soft: float = 0.0,
) -> None:
    """Paste `count` random-shaped cut-outs of random negatives into `image`, in place.

    Each cut-out is centred on a random pixel of `anchor_mask` (so it overlaps the rails). Where
    it lands, `target` is set to `label` (None leaves the target alone, as for obstacles that
    must stay inside a proposed rail mask).

    With probability `soft` a cut-out is composited the way FishyRails pastes obstacles (seed
    §1.4): a Gaussian-feathered alpha (sigma 0.5-2.5 px) and, half of the time, half of the
    brightness difference to the ground removed; it is labelled where alpha > 0.25, so faint,
    blended object edges count as "not railway" too. Otherwise the cut-out has a hard edge.

    Shapes:
        image: (H, W, 3) uint8; target, anchor_mask: (H, W); negatives: (M, S, S, 3) uint8.
    """
    height, width = target.shape
    ys, xs = np.nonzero(anchor_mask)
    if not len(ys):
        return
    for _ in range(count):
        side_h = max(4, int(rng.uniform(*size_range) * min(height, width)))
        side_w = max(4, int(side_h * rng.uniform(0.5, 2.0)))
        side_w = min(side_w, width)
        side_h = min(side_h, height)
        source = negatives[int(rng.integers(len(negatives)))]
        sy = int(rng.integers(0, source.shape[0] - side_h + 1))
        sx = int(rng.integers(0, source.shape[1] - side_w + 1))
        patch = source[sy : sy + side_h, sx : sx + side_w]
        blob = random_blob(rng, side_h, side_w)
        k = int(rng.integers(len(ys)))
        top = int(np.clip(ys[k] - side_h // 2, 0, height - side_h))
        left = int(np.clip(xs[k] - side_w // 2, 0, width - side_w))
        region = image[top : top + side_h, left : left + side_w]
        covered = blob
        if soft > 0 and rng.random() < soft:
            covered = _blend_softly(region, patch, blob, rng)
        else:
            region[blob] = patch[blob]
        if label is not None:
            target[top : top + side_h, left : left + side_w][covered] = label


def greyed(image: np.ndarray, rails: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A negative turned grey and brought to the brightness of the rail pixels it stands in for.

    Bundled photos and procedural clutter are colourful, but much of what lands on a track (a
    grey car, a white shirt, a concrete block, a sheep) is grey. Without grey negatives the
    network learns the shortcut "grey = railway, colourful = not" and calls a flat grey square on
    the rails railway (``python -m core probe`` measures it). Texture stays untouched, so only
    structure can tell these negatives from ballast. On the embedded world this made validation
    worse (see the local_* recipes' comments): its own rails are often smooth and grey too.

    Args:
        image: (H, W, 3) uint8.
        rails: (N, 3) uint8 rail pixels of the paired crop; N = 0 keeps the brightness.
        rng: saturation kept ~ U(0, 0.3), brightness moved U(0.5, 1) of the way to the rails'.

    Returns:
        (H, W, 3) uint8.
    """
    x = image.astype(np.float32)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.0, 0.3)
    if len(rails):
        x += rng.uniform(0.5, 1.0) * (float(rails.mean()) - float(x.mean()))
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def _blend_softly(
    region: np.ndarray, patch: np.ndarray, blob: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Feathered, brightness-matched composite of `patch` over `region` (in place); its label."""
    import cv2

    alpha = cv2.GaussianBlur(blob.astype(np.float32), (0, 0), rng.uniform(0.5, 2.5))[..., None]
    obj = patch.astype(np.float32)
    if blob.any() and rng.random() < 0.5:
        obj += (region[blob].mean() - obj[blob].mean()) / 2
    mixed = alpha * obj + (1 - alpha) * region.astype(np.float32)
    region[:] = np.clip(mixed + 0.5, 0, 255).astype(np.uint8)
    return alpha[..., 0] > 0.25


def with_obstacle_halo(labels: np.ndarray, halo: int) -> np.ndarray:
    """Relabel railway pixels within `halo` px (square neighbourhood) of an obstacle as obstacle.

    Args:
        labels: (N, S, S) uint8, 0 no loss, 1 railway, 2 obstacle.
        halo: px, >= 1.

    Returns:
        A new (N, S, S) uint8 array; pixels without loss stay without loss.
    """
    import cv2

    from core.data.fishyrails import OBSTACLE_LABEL, RAIL_LABEL

    kernel = np.ones((2 * halo + 1, 2 * halo + 1), np.uint8)
    out = labels.copy()
    for one in out:
        near = cv2.dilate((one == OBSTACLE_LABEL).astype(np.uint8), kernel) > 0
        one[near & (one == RAIL_LABEL)] = OBSTACLE_LABEL
    return out


class PatchBatches:
    """``batches(step) -> SegmentationBatch`` for PatchClass (see the module docstring).

    Shapes:
        every batch: images (B, s, s, 3), target and loss_mask (B, s, s), s = ``sampling.sub_crop``.
    """

    def __init__(
        self,
        pools: PatchPools,
        sampling: PatchSamplingConfig,
        augment: AugmentConfig,
        batch_size: int,
        seed: int,
    ) -> None:
        if len(pools.images) == 0 or len(pools.negatives) == 0:
            raise ValueError("PatchBatches needs at least one rail crop and one negative")
        crop = pools.images.shape[1]
        if sampling.sub_crop > crop:
            raise ValueError(f"sampling.sub_crop {sampling.sub_crop} exceeds the crop side {crop}")
        if sampling.obstacle_halo and len(pools.object_masks):
            pools = replace(
                pools, object_masks=with_obstacle_halo(pools.object_masks, sampling.obstacle_halo)
            )
        # PatchDiff: 6-channel crops (image ‖ its reconstruction); a negative is paired with the
        # reconstruction of the rail crop whose mask it borrows (seed §4.1, mode 1).
        self.paired = pools.images.shape[-1] == 6
        if self.paired and len(pools.object_images) and pools.object_images.shape[-1] != 6:
            raise ValueError("paired (6-channel) crops need 6-channel object crops too")
        if self.paired and sampling.pasted_fraction:
            raise ValueError("sampling.pasted_fraction is not supported for PatchDiff pairs")
        self.pools = pools
        self.sampling = sampling
        # Float loss weights instead of a bool mask only when obstacle pixels weigh differently.
        self.weighted = sampling.object_weight != 1.0
        self.augment = augment
        self.batch_size = batch_size
        self.seed = seed
        self.negative_ids = np.arange(len(pools.negatives))
        if sampling.negative_kinds:
            kinds = np.asarray(pools.negative_sources)
            if len(kinds) != len(pools.negatives):
                raise ValueError("sampling.negative_kinds needs the negative pool's sources")
            self.negative_ids = np.flatnonzero(np.isin(kinds, sampling.negative_kinds))
            if not len(self.negative_ids):
                raise ValueError(
                    f"sampling.negative_kinds {list(sampling.negative_kinds)} keep no negative; "
                    f"the pool has {sorted(set(pools.negative_sources))}"
                )

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One (image, target, loss_mask) triple: (s, s, 3) uint8, (s, s) uint8, (s, s) uint8.

        The loss mask is float32 loss weights instead when ``sampling.object_weight`` != 1.
        """
        s = self.sampling.sub_crop
        # No draw at all without object crops: recipes without them keep their random stream.
        if len(self.pools.object_images) and rng.random() < self.sampling.object_fraction:
            # An object positive: the window is centred near the obstacle, so it is in view.
            k = int(rng.integers(len(self.pools.object_images)))
            side = self._window_side(rng)
            object_labels = self.pools.object_masks[k]
            top, left = _window(rng, object_labels == 2, side)
            window = (slice(top, top + side), slice(left, left + side))
            labels = _resize(object_labels[window], s, nearest=True)
            image = _resize(self.pools.object_images[k][window], s).copy()
            weight = (labels > 0).astype(np.float32)
            weight[labels == 2] = self.sampling.object_weight
            return self._finish(image, (labels == 1).astype(np.uint8), weight, rng)
        i = int(rng.integers(len(self.pools.images)))
        side = self._window_side(rng)
        top, left = _window(rng, self.pools.masks[i], side)
        window = (slice(top, top + side), slice(left, left + side))
        labels = _resize(self.pools.masks[i][window], s, nearest=True)
        # Labels: 0 no loss, 1 railway, 2 a labelled obstacle on the rails (loss, target 0).
        loss_mask = (labels > 0).astype(np.uint8)
        if rng.random() < self.sampling.negative_fraction:
            n = int(self.negative_ids[rng.integers(len(self.negative_ids))])
            negative = self.pools.negatives[n]
            zoom = rng.uniform(1.0, self.sampling.negative_zoom)
            side_n = int(np.clip(round(s / zoom), 8, negative.shape[0]))
            ny = int(rng.integers(0, negative.shape[0] - side_n + 1))
            nx = int(rng.integers(0, negative.shape[1] - side_n + 1))
            image = _resize(negative[ny : ny + side_n, nx : nx + side_n], s).copy()
            sources = self.pools.negative_sources
            if (not sources or sources[n] != "scenes") and rng.random() < self.sampling.grey:
                rails = self.pools.images[i][window][..., :3][self.pools.masks[i][window] > 0]
                image = greyed(image, rails, rng)
            if self.paired:
                reconstruction = _resize(self.pools.images[i][window][..., 3:], s)
                image = np.concatenate([image, reconstruction], axis=-1)
            target = np.zeros((s, s), np.uint8)
        else:
            image = _resize(self.pools.images[i][window], s).copy()
            target = (labels == 1).astype(np.uint8)
            if rng.random() < self.sampling.pasted_fraction:
                count = int(rng.integers(1, self.sampling.pasted_max + 1))
                paste_cutouts(
                    image,
                    target,
                    loss_mask,
                    self.pools.negatives,
                    rng,
                    count,
                    self.sampling.pasted_size,
                    soft=self.sampling.pasted_soft,
                )
        return self._finish(image, target, loss_mask, rng)

    def _window_side(self, rng: np.random.Generator) -> int:
        """Side in crop px of the window resized to the sub-crop (scale jitter), one draw."""
        jitter = np.log1p(self.sampling.scale_jitter)
        side = round(self.sampling.sub_crop * np.exp(rng.uniform(-jitter, jitter)))
        return int(np.clip(side, 8, self.pools.images.shape[1]))

    def _finish(
        self, image: np.ndarray, target: np.ndarray, loss_mask: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flip and photometric augmentation, alike for every kind of sample.

        The loss mask comes back as uint8 {0, 1}, or as float32 weights when
        ``sampling.object_weight`` != 1 (so that a batch stacks one dtype).
        """
        loss_mask = loss_mask.astype(np.float32 if self.weighted else np.uint8)
        if rng.random() < self.augment.flip:
            image, target, loss_mask = image[:, ::-1], target[:, ::-1], loss_mask[:, ::-1]
        if self.paired:
            return photometric_pair(image, rng, self.augment), target, loss_mask
        return photometric(image, rng, self.augment), target, loss_mask

    def __call__(self, step: int) -> SegmentationBatch:
        rng = step_rng(self.seed, step)
        images, targets, masks = zip(
            *(self.sample(rng) for _ in range(self.batch_size)), strict=True
        )
        masks = np.ascontiguousarray(np.stack(masks))
        return SegmentationBatch(
            images=torch.from_numpy(np.stack(images)),
            target=torch.from_numpy(np.ascontiguousarray(np.stack(targets))),
            loss_mask=torch.from_numpy(masks if self.weighted else masks.astype(bool)),
        )


@dataclass(frozen=True)
class ReconstructionBatch:
    """One auto-encoder batch.

    Attributes:
        images: (B, s, s, 3) uint8 RGB tensor, input and target alike.
        rail_mask: (B, s, s) uint8 tensor {0, 1}, the condition of the discriminator.
    """

    images: torch.Tensor
    rail_mask: torch.Tensor


class ReconstructionBatches:
    """``batches(step) -> ReconstructionBatch``: windows of obstacle-free rail crops.

    A window of side ``sub_crop`` x (1 ± scale_jitter) anywhere in a crop (the AE reconstructs the
    whole image, not only the rails), resized to ``sub_crop``, flipped and photometrically
    jittered like the local detector's samples, so neither learns the world's palette.
    """

    def __init__(
        self,
        images: np.ndarray,
        masks: np.ndarray,
        sampling: ReconstructionSamplingConfig,
        augment: AugmentConfig,
        batch_size: int,
        seed: int,
    ) -> None:
        if len(images) == 0:
            raise ValueError("ReconstructionBatches needs at least one crop")
        if sampling.sub_crop > images.shape[1] * (1 + sampling.scale_jitter):
            raise ValueError(f"sampling.sub_crop {sampling.sub_crop} exceeds the crop side")
        self.images = images
        self.masks = masks
        self.sampling = sampling
        self.augment = augment
        self.batch_size = batch_size
        self.seed = seed

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One (image (s, s, 3) uint8, rail mask (s, s) uint8) pair."""
        s = self.sampling.sub_crop
        i = int(rng.integers(len(self.images)))
        jitter = np.log1p(self.sampling.scale_jitter)
        side = round(s * np.exp(rng.uniform(-jitter, jitter)))
        side = int(np.clip(side, 8, self.images.shape[1]))
        top = int(rng.integers(0, self.images.shape[1] - side + 1))
        left = int(rng.integers(0, self.images.shape[2] - side + 1))
        window = (slice(top, top + side), slice(left, left + side))
        image = _resize(self.images[i][window], s)
        rails = _resize((self.masks[i][window] > 0).astype(np.uint8), s, nearest=True)
        if rng.random() < self.augment.flip:
            image, rails = image[:, ::-1], rails[:, ::-1]
        return photometric(np.ascontiguousarray(image), rng, self.augment), rails

    def __call__(self, step: int) -> ReconstructionBatch:
        rng = step_rng(self.seed, step)
        images, rails = zip(*(self.sample(rng) for _ in range(self.batch_size)), strict=True)
        return ReconstructionBatch(
            images=torch.from_numpy(np.stack(images)),
            rail_mask=torch.from_numpy(np.ascontiguousarray(np.stack(rails))),
        )


# --------------------------------------------------------------------------------------------
# Rail-mask data


@dataclass(frozen=True)
class FramePool:
    """Frames for the rail-mask proposer, all at one working size.

    Attributes:
        images: (N, h, w, 3) uint8.
        masks: (N, h, w) uint8 {0, 1}, every track's rail mask (seed convention).
        negatives: (M, S, S, 3) uint8 cut-out material for obstacles on the track.
        description: for the card.
    """

    images: np.ndarray
    masks: np.ndarray
    negatives: np.ndarray
    description: dict[str, Any]


_FRAME = (1920, 1080)  # (width, height) of the rendered scenes the windows are cut from


def frame_shape(working_size: int) -> tuple[int, int]:
    """(h, w) of 16:9 training frames with long side `working_size`."""
    return round(working_size * TRAINING_ASPECT), working_size


def render_frames(
    first_seed: int,
    count: int,
    shape: tuple[int, int],
    *,
    zoom: float,
    trackless_fraction: float,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render `count` embedded-world frames (scene seeds first_seed, first_seed + 1, ...).

    Each frame is a random window of the 1920x1080 scene (zoom up to `zoom`, aspect jittered by
    up to 20 %, so rails appear at several scales and slight anisotropy) rendered straight to
    `shape`; a `trackless_fraction` of scenes has no track at all.

    Returns:
        images (count, h, w, 3) uint8 and rail masks (count, h, w) uint8.
    """
    from core.world.render import render
    from core.world.scene import sample_scene

    h, w = shape
    images = np.zeros((count, h, w, 3), np.uint8)
    masks = np.zeros((count, h, w), np.uint8)
    for k in range(count):
        seed = first_seed + k
        rng = np.random.default_rng([seed, 7])
        with_track = bool(rng.random() >= trackless_fraction)
        spec = sample_scene(seed, width=_FRAME[0], height=_FRAME[1], with_track=with_track)
        frame_w, frame_h = float(_FRAME[0]), float(_FRAME[1])
        scale = 1.0 / rng.uniform(1.0, zoom)
        win_w = frame_w * scale
        win_h = min(frame_h, win_w * (h / w) * rng.uniform(0.8, 1.2))
        x0 = rng.uniform(0.0, frame_w - win_w)
        # Keep the bottom of the frame in most windows: that is where the track starts.
        y0 = frame_h - win_h if rng.random() < 0.7 else rng.uniform(0.0, frame_h - win_h)
        out = render(spec, window=(x0, y0, x0 + win_w, y0 + win_h), out_size=(w, h))
        images[k] = out.image
        masks[k] = out.rail_mask
        if progress and (k + 1) % 50 == 0:
            progress({"phase": "data", "message": f"rendered {k + 1}/{count} frames"})
    return images, masks


def prepare_frame_pool(
    config: RailMaskDataConfig,
    working_size: int,
    *,
    validation: bool = False,
    root: Path | None = None,
    progress: Progress | None = None,
) -> FramePool:
    """Render (or reuse from the cache) the training or validation frames of a rail-mask recipe."""
    from core.io.images import write_npy

    count = config.val_frames if validation else config.frames
    first = config.val_seed if validation else config.frames_seed
    key = {
        "first_seed": first,
        "count": count,
        "working_size": working_size,
        "zoom": config.zoom,
        "trackless_fraction": config.trackless_fraction,
        "negatives_seed": config.negatives_seed,
    }
    folder = cache_dir("railmask", key, root)
    if not _is_complete(folder):
        if progress:
            progress({"phase": "data", "message": f"rendering {count} frames"})
        images, masks = render_frames(
            first,
            count,
            frame_shape(working_size),
            zoom=config.zoom,
            trackless_fraction=config.trackless_fraction,
            progress=progress,
        )
        write_npy(folder / "images.npy", images)
        write_npy(folder / "masks.npy", masks)
        negatives = np.zeros((0, 64, 64, 3), np.uint8)
        if not validation:
            from core.world.negatives import default_negatives

            # Cut-outs for the track need objects and clutter, not whole (slow) scenes.
            source = default_negatives(config.negatives_seed, with_scenes=False)
            rng = np.random.default_rng(config.negatives_seed)
            negatives = np.stack([source.sample(rng, size=128) for _ in range(200)])
        write_npy(folder / "negatives.npy", negatives)
        _mark_complete(folder, key)
    images = np.load(folder / "images.npy", allow_pickle=False)
    masks = np.load(folder / "masks.npy", allow_pickle=False)
    description = {
        "frames": f"{len(images)} embedded-world frames from seed {first}",
        "size": list(images.shape[1:3]),
    }
    if config.frames_folder and not validation:
        own_images, own_masks = _read_frames_folder(Path(config.frames_folder), images.shape[1:3])
        images = np.concatenate([images, own_images])
        masks = np.concatenate([masks, own_masks])
        description["folder_frames"] = f"{len(own_images)} frames from {config.frames_folder}"
    return FramePool(
        images=images,
        masks=masks,
        negatives=np.load(folder / "negatives.npy", allow_pickle=False),
        description=description,
    )


def _read_frames_folder(folder: Path, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A folder's NAME.png + NAME_mask.png frames at (h, w) = `shape` (area / nearest resize).

    Raises:
        ValueError: no frame with a mask in the folder.
    """
    from core.io.images import list_images, read_image, read_mask

    images, masks = [], []
    for path in list_images(folder, exclude_suffixes=("_mask.png", "_obstacle.png")):
        mask_path = path.with_name(f"{path.stem}_mask.png")
        if not mask_path.is_file():
            continue
        image = read_image(path)
        mask = (read_mask(mask_path, expected_shape=image.shape[:2]) > 0).astype(np.uint8)
        image, mask = resize_frame(image, mask, shape)
        images.append(image)
        masks.append(mask)
    if not images:
        raise ValueError(f"{folder}: no NAME.png + NAME_mask.png frames found")
    return np.stack(images), np.stack(masks)


def resize_frame(
    image: np.ndarray, mask: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """A frame and its rail mask at (h, w) = `shape`.

    The image is area-averaged, the mask resized nearest so it stays {0, 1}.
    """
    import cv2

    height, width = shape
    return (
        cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA),
        cv2.resize(mask, (width, height), interpolation=cv2.INTER_NEAREST),
    )


class RailMaskBatches:
    """``batches(step) -> SegmentationBatch`` of whole frames; every pixel supervised.

    A `obstacle_fraction` of frames gets negative cut-outs pasted on the track while the target
    keeps them as rail: the proposer must include obstacles in the mask, or the local detector
    would never look at them.
    """

    def __init__(
        self,
        pool: FramePool,
        augment: AugmentConfig,
        batch_size: int,
        seed: int,
        obstacle_fraction: float = 0.3,
    ) -> None:
        if len(pool.images) == 0:
            raise ValueError("RailMaskBatches needs at least one frame")
        self.pool = pool
        self.augment = augment
        self.batch_size = batch_size
        self.seed = seed
        self.obstacle_fraction = obstacle_fraction

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        i = int(rng.integers(len(self.pool.images)))
        image = self.pool.images[i].copy()
        target = self.pool.masks[i].copy()
        if len(self.pool.negatives) and target.any() and rng.random() < self.obstacle_fraction:
            count = int(rng.integers(1, 3))
            paste_cutouts(
                image, target, target, self.pool.negatives, rng, count, (0.04, 0.15), label=None
            )
        if rng.random() < self.augment.flip:
            image, target = image[:, ::-1], target[:, ::-1]
        return photometric(image, rng, self.augment), np.ascontiguousarray(target)

    def __call__(self, step: int) -> SegmentationBatch:
        rng = step_rng(self.seed, step)
        images, targets = zip(*(self.sample(rng) for _ in range(self.batch_size)), strict=True)
        target = torch.from_numpy(np.stack(targets))
        return SegmentationBatch(
            images=torch.from_numpy(np.stack(images)),
            target=target,
            loss_mask=torch.ones_like(target, dtype=torch.bool),
        )
