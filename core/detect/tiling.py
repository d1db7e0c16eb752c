"""Score a full frame the way the network was trained: 224 px crops along the track, stitched back.

PatchClass learns what rail looks like at one scale: crops of side w = 2 d around a track midpoint
(d = rail distance, seed §1.3), resized to 224, so one metre is ~75 px whatever the distance. A
1920x1080 frame scored whole would show the near track ~5x larger and the far track ~4x smaller
than that. So the frame is cut into the same kind of crops (down to `min_side` px, to reach the far
field), each is scored at 224, the map is resized back to the crop's box and overlapping crops are
averaged. Pixels no crop touches get score 0 and coverage False.

Every track of the rail mask is visited, not only the ego track: `core.data.crops` follows the
main track; here the rows it followed are erased from a copy of the mask and the next track is
followed, up to `max_tracks` times. Near the camera, where 2 d exceeds the frame, the side is capped
at the frame's shorter side (the scale is then slightly off, but the near field stays covered).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# score_batch: (B, S, S, 3) uint8 crops -> (B, S, S) float32 anomaly maps in [0, 1].
BatchScorer = Callable[[np.ndarray], np.ndarray]
Progress = Callable[[int, int], None]


@dataclass(frozen=True, slots=True)
class TilingConfig:
    """How a frame is cut into network crops.

    Attributes:
        crop_out: side the crops are resized to for the network (px); the training crop size.
        min_side: smallest crop side in frame px; the seed's 128 misses the far field.
        whole_max_side: images with both sides <= this are scored whole at native scale (a crop).
        batch_size: crops per forward pass.
        max_tracks: most tracks followed in one mask (ego track first).
    """

    crop_out: int = 224
    min_side: int = 48
    whole_max_side: int = 512
    batch_size: int = 8
    max_tracks: int = 6

    def __post_init__(self) -> None:
        for name in ("crop_out", "min_side", "whole_max_side", "batch_size", "max_tracks"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TilingConfig.{name} must be a positive integer, got {value!r}")
        if self.crop_out % 2:
            raise ValueError(
                f"TilingConfig.crop_out must be even (U-Net halving), got {self.crop_out}"
            )


def crop_boxes_all_tracks(rail_mask: np.ndarray, config: TilingConfig | None = None) -> list:
    """Crop boxes along every track of a rail mask, ego track first, each near -> far.

    Args:
        rail_mask: (H, W) {0, 1}.
        config: tiling settings (min_side, max_tracks).

    Returns:
        list of `core.data.crops.CropBox`, all inside the frame.
    """
    from core.data.crops import boxes_along, main_track_profile

    config = config or TilingConfig()
    mask = np.asarray(rail_mask)
    if mask.ndim != 2:
        raise ValueError(f"rail_mask must be (H, W), got shape {mask.shape}")
    height, width = mask.shape
    remaining = (mask != 0).astype(np.uint8)
    max_distance = min(height, width) / 2.0
    boxes = []
    for _ in range(config.max_tracks):
        profile = main_track_profile(remaining)
        if len(profile.rows) == 0:
            break
        points = np.stack([profile.centres, profile.rows.astype(np.float64)], axis=1)
        distances = np.minimum(profile.widths, max_distance)
        boxes.extend(
            boxes_along(
                points, distances, (width, height), min_side=config.min_side, shift_inside=True
            )
        )
        erased = 0
        for row, centre, run_width in zip(
            profile.rows, profile.centres, profile.widths, strict=True
        ):
            # a 2 px margin takes the anti-aliased rail-head edge with the run
            x0 = max(0, int(np.floor(centre - run_width / 2.0)) - 2)
            x1 = min(width, int(np.ceil(centre + run_width / 2.0)) + 2)
            erased += int(remaining[row, x0:x1].sum())
            remaining[row, x0:x1] = 0
        if erased == 0:  # nothing left that the profile can follow
            break
    return boxes


def score_boxes(
    image: np.ndarray,
    boxes: list,
    score_batch: BatchScorer,
    config: TilingConfig | None = None,
    progress: Progress | None = None,
) -> np.ndarray:
    """Score `boxes` of `image`, each cut and resized to `config.crop_out` px.

    Args:
        image: (H, W, 3) uint8 RGB frame.
        boxes: crop boxes (CropBox or (l, t, r, b), exclusive); parts outside are padded as
            `core.data.crops.cut_crop` does.
        score_batch: the network, (B, S, S, 3) uint8 -> (B, S, S) float32 in [0, 1].
        config: crop_out and batch_size.
        progress: called as progress(done_crops, total_crops) after each batch.

    Returns:
        (len(boxes), S, S) float32 crop maps in [0, 1], S = `config.crop_out`.
    """
    from core.data.crops import cut_crop

    config = config or TilingConfig()
    plain = _plain_boxes(boxes)
    side = config.crop_out
    maps = []
    for start in range(0, len(plain), config.batch_size):
        chunk = plain[start : start + config.batch_size]
        crops = np.stack([cut_crop(image, box, side) for box in chunk])
        scored = np.asarray(score_batch(crops), dtype=np.float32)
        if scored.shape != (len(chunk), side, side):
            raise ValueError(
                f"score_batch returned shape {scored.shape}, expected {len(chunk), side, side}"
            )
        maps.append(scored)
        if progress is not None:
            progress(min(start + config.batch_size, len(plain)), len(plain))
    return np.concatenate(maps) if maps else np.zeros((0, side, side), np.float32)


def crop_masks(rail_mask: np.ndarray, boxes: list, side: int) -> np.ndarray:
    """The rail mask cut like the crops: (len(boxes), side, side) uint8 {0, 1}, nearest."""
    from core.data.crops import cut_crop

    plain = _plain_boxes(boxes)
    if not plain:
        return np.zeros((0, side, side), np.uint8)
    return np.stack(
        [(cut_crop(rail_mask, box, side, nearest=True) > 0).astype(np.uint8) for box in plain]
    )


def paste_back(
    boxes: list, crop_maps: np.ndarray, shape: tuple[int, int], combine: str = "mean"
) -> tuple[np.ndarray, np.ndarray]:
    """Resize crop maps back onto their boxes (bilinear) and combine where boxes overlap.

    Args:
        boxes: crop boxes, as scored.
        crop_maps: (len(boxes), S, S) float32 in [0, 1].
        shape: (H, W) of the frame.
        combine: "mean" (average of the crops covering a pixel) or "max".

    Returns:
        (map (H, W) float32 in [0, 1], 0 where uncovered; coverage (H, W) bool).
    """
    import cv2

    if combine not in ("mean", "max"):
        raise ValueError(f"combine must be 'mean' or 'max', got {combine!r}")
    plain = _plain_boxes(boxes)
    if len(plain) != len(crop_maps):
        raise ValueError(f"{len(plain)} boxes but {len(crop_maps)} crop maps")
    height, width = shape
    total = np.zeros((height, width), dtype=np.float32)
    count = np.zeros((height, width), dtype=np.float32)
    for (left, top, right, bottom), crop_map in zip(plain, crop_maps, strict=True):
        x0, y0, x1, y1 = max(left, 0), max(top, 0), min(right, width), min(bottom, height)
        if x1 <= x0 or y1 <= y0:
            continue
        back = cv2.resize(
            np.asarray(crop_map, dtype=np.float32),
            (right - left, bottom - top),
            interpolation=cv2.INTER_LINEAR,
        )
        piece = back[y0 - top : y1 - top, x0 - left : x1 - left]
        target = total[y0:y1, x0:x1]
        if combine == "mean":
            target += piece
        else:
            np.maximum(target, piece, out=target)
        count[y0:y1, x0:x1] += 1.0
    coverage = count > 0
    if combine == "mean":
        np.divide(total, count, out=total, where=coverage)
    np.clip(total, 0.0, 1.0, out=total)  # bilinear resizing stays in range; rounding may not
    return total, coverage


def stitch_crops(
    image: np.ndarray,
    boxes: list,
    score_batch: BatchScorer,
    config: TilingConfig | None = None,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Score `boxes` of `image` at `config.crop_out` px and average them back into a frame map.

    `score_boxes` then `paste_back(..., "mean")`; see those for the arguments.

    Returns:
        (anomaly_map (H, W) float32 in [0, 1], 0 where uncovered; coverage (H, W) bool).
    """
    maps = score_boxes(image, boxes, score_batch, config, progress)
    return paste_back(boxes, maps, image.shape[:2], "mean")


def crop_density(
    boxes: list,
    crop_maps: np.ndarray,
    masks: np.ndarray,
    shape: tuple[int, int],
    density_kernel: int,
) -> np.ndarray:
    """A frame's density ρ made at the crops' scale: each crop's ρ, the highest crop kept.

    Each crop's ρ is the K_d x K_d mean of its own map inside its own rail mask, in crop px
    (`core.detect.localise.density_map`), exactly as on an evaluation crop; the crop densities
    are resized back onto their boxes and a frame pixel takes the highest. Why not the density of
    the averaged frame map: the card's (K_d, θ) were chosen on 224 px crops, where K_d = 7 spans
    a few centimetres of track whatever the distance, while in frame px it spans metres far away
    and millimetres near the camera; and averaging overlapping crops dilutes an obstacle that only
    one crop sees at the right scale (on 120 world frames of both styles with exact masks, 51 of
    them with an obstacle, the averaged map found 20 obstacles at the default and the crops' own ρ
    32, for 4 of 69 clean frames flagged instead of 2; docs/BENCHMARKS.md, "Whole frames").

    Args:
        boxes: crop boxes, as scored.
        crop_maps: (B, S, S) float32 anomaly maps in [0, 1] of those crops.
        masks: (B, S, S) {0, 1} rail masks of the crops (`crop_masks`).
        shape: (H, W) of the frame.
        density_kernel: K_d, odd, in crop px.

    Returns:
        (H, W) float32 ρ in [0, 1]; 0 where no crop reaches.
    """
    from core.detect.localise import check_kernel, density_map

    kernel = check_kernel(density_kernel)
    if len(masks) != len(crop_maps):
        raise ValueError(f"{len(crop_maps)} crop maps but {len(masks)} crop masks")
    densities = (
        np.stack([density_map(m, e, kernel) for m, e in zip(crop_maps, masks, strict=True)])
        if len(crop_maps)
        else np.asarray(crop_maps, dtype=np.float32)
    )
    return paste_back(boxes, densities, shape, "max")[0]


def _plain_boxes(boxes: list) -> list[tuple[int, int, int, int]]:
    return [b.box if hasattr(b, "box") else tuple(int(v) for v in b) for b in boxes]
