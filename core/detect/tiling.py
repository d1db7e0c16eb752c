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


def stitch_crops(
    image: np.ndarray,
    boxes: list,
    score_batch: BatchScorer,
    config: TilingConfig | None = None,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Score `boxes` of `image` at `config.crop_out` px and average them back into a frame map.

    Args:
        image: (H, W, 3) uint8 RGB frame.
        boxes: crop boxes (CropBox or (l, t, r, b), exclusive); parts outside are clipped.
        score_batch: the network, (B, S, S, 3) uint8 -> (B, S, S) float32 in [0, 1].
        config: crop_out and batch_size.
        progress: called as progress(done_crops, total_crops) after each batch.

    Returns:
        (anomaly_map (H, W) float32 in [0, 1], 0 where uncovered; coverage (H, W) bool).
    """
    import cv2

    from core.data.crops import cut_crop

    config = config or TilingConfig()
    height, width = image.shape[:2]
    total = np.zeros((height, width), dtype=np.float32)
    count = np.zeros((height, width), dtype=np.float32)
    plain = [b.box if hasattr(b, "box") else tuple(int(v) for v in b) for b in boxes]
    side = config.crop_out
    for start in range(0, len(plain), config.batch_size):
        chunk = plain[start : start + config.batch_size]
        crops = np.stack([cut_crop(image, box, side) for box in chunk])
        maps = np.asarray(score_batch(crops), dtype=np.float32)
        if maps.shape != (len(chunk), side, side):
            raise ValueError(
                f"score_batch returned shape {maps.shape}, expected {len(chunk), side, side}"
            )
        for (left, top, right, bottom), crop_map in zip(chunk, maps, strict=True):
            back = cv2.resize(
                crop_map, (right - left, bottom - top), interpolation=cv2.INTER_LINEAR
            )
            x0, y0, x1, y1 = max(left, 0), max(top, 0), min(right, width), min(bottom, height)
            if x1 <= x0 or y1 <= y0:
                continue
            total[y0:y1, x0:x1] += back[y0 - top : y1 - top, x0 - left : x1 - left]
            count[y0:y1, x0:x1] += 1.0
        if progress is not None:
            progress(min(start + config.batch_size, len(plain)), len(plain))
    coverage = count > 0
    np.divide(total, count, out=total, where=coverage)
    np.clip(total, 0.0, 1.0, out=total)  # bilinear resizing stays in range; rounding may not
    return total, coverage
