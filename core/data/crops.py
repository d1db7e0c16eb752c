"""Square ROI crops along a railway track (seed §1.3), from rail polylines or from a rail mask.

A crop is centred on a track midpoint m with rail distance d (px between the two rails): its side is
w = 2 d, so the track gauge fills about half of the crop and, after resizing to 224 px, one
metre is a nearly constant ~75 px whatever the distance to the camera. The midpoint sits a quarter
of the side above the bottom edge, so the crop looks mostly "up the track".

Boxes follow the project convention (left, top, right, bottom) with right/bottom exclusive.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# Seed §1.3 defaults.
MIN_SIDE_PX = 128  # the seed's `crop_width`: the smallest crop side in source pixels
DISTANCE_FACTOR = 2.0  # crop side w = 2 d
MIDPOINT_FROM_BOTTOM = 0.25  # midpoint sits w/4 above the bottom edge
# Main-rail test: the pair reaches the bottom tenth of the frame inside its central third.
MAIN_CENTRE_FRACTION = 1.0 / 6.0
MAIN_BOTTOM_FRACTION = 1.0 / 10.0


@dataclass(frozen=True)
class CropBox:
    """One square ROI crop in frame pixels.

    Attributes:
        left, top, right, bottom: the box; right/bottom exclusive, all inside the frame.
        midpoint: (x, y) frame px of the track midpoint the crop was built on.
        rail_distance_px: d, the distance between the two rails at the midpoint (px); side ≈ 2 d.
    """

    left: int
    top: int
    right: int
    bottom: int
    midpoint: tuple[float, float]
    rail_distance_px: float

    @property
    def box(self) -> tuple[int, int, int, int]:
        return (self.left, self.top, self.right, self.bottom)

    @property
    def width(self) -> int:
        return self.right - self.left

    @property
    def height(self) -> int:
        return self.bottom - self.top

    def to_json(self) -> dict[str, Any]:
        return {
            "box": list(self.box),
            "midpoint": [float(self.midpoint[0]), float(self.midpoint[1])],
            "rail_distance_px": float(self.rail_distance_px),
        }


@dataclass(frozen=True)
class PolylinePair:
    """Left and right rail polylines of one track, like RailSem19's ``polyline-pair``.

    The world renderer's ``RailPair`` has the same fields; any object with ``left`` and ``right``
    (and optionally ``is_main``) is accepted wherever a pair is expected.

    Attributes:
        left, right: (N, 2) float frame px, (x, y) per point.
        is_main: whether the producer marked it the ego track (informational; the crop rules use
            the seed's geometric main-rail test).
    """

    left: np.ndarray
    right: np.ndarray
    is_main: bool = False


@dataclass(frozen=True)
class Midpoints:
    """Result of `compute_midpoints`.

    Attributes:
        points: (N, 2) float64, floor((short + long) / 2) per pair of matched points.
        distances: (N,) float64, Euclidean distance between the matched points (d, px).
        short, long: (N, 2) float64, the matched points of the shorter / longer polyline.
        left_is_long: True when the left polyline has at least as many points as the right.
    """

    points: np.ndarray
    distances: np.ndarray
    short: np.ndarray
    long: np.ndarray
    left_is_long: bool


def _as_polyline(points: Any, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) == 0:
        raise ValueError(
            f"{name} polyline must be a non-empty (N, 2) array of (x, y), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} polyline holds non-finite coordinates")
    return arr


def compute_midpoints(left: Any, right: Any, *, seed_compatible: bool = False) -> Midpoints:
    """Pair the points of two rail polylines and return midpoints and rail distances (seed §1.2).

    The polyline with more points is "long" (ties: the left one). Both are walked in order: for each
    long point the pointer into the short polyline advances while the next short point is strictly
    closer in y, i.e. it stops at the local minimum of |Δy|, and clamps at the last short point.

    Args:
        left: (N, 2) left rail polyline in px, (x, y).
        right: (M, 2) right rail polyline in px.
        seed_compatible: Seed quirk: while matching the *first* long point, every short point the
            pointer passes also yields a pair, which adds a few extra pairs near the start.

    Returns:
        Midpoints with one entry per long point (plus the seed's extras when asked).
    """
    left = _as_polyline(left, "left")
    right = _as_polyline(right, "right")
    left_is_long = len(left) >= len(right)
    long_line, short_line = (left, right) if left_is_long else (right, left)
    short_idx: list[int] = []
    long_idx: list[int] = []
    j = 0
    for i, point in enumerate(long_line):
        y = point[1]
        while j + 1 < len(short_line) and abs(short_line[j + 1, 1] - y) < abs(short_line[j, 1] - y):
            if seed_compatible and i == 0:
                short_idx.append(j)
                long_idx.append(i)
            j += 1
        short_idx.append(j)
        long_idx.append(i)
    short_pts = short_line[short_idx]
    long_pts = long_line[long_idx]
    return Midpoints(
        points=np.floor((short_pts + long_pts) / 2.0),
        distances=np.linalg.norm(short_pts - long_pts, axis=1),
        short=short_pts,
        long=long_pts,
        left_is_long=left_is_long,
    )


def is_main_track(points: np.ndarray, frame_size: tuple[int, int]) -> bool:
    """Seed main-rail test: some midpoint lies in the central third and the bottom tenth.

    Args:
        points: (N, 2) midpoints in px.
        frame_size: (W, H) of the frame.
    """
    width, height = frame_size
    centred = np.abs(points[:, 0] - width / 2.0) < width * MAIN_CENTRE_FRACTION
    low = (height - points[:, 1]) < height * MAIN_BOTTOM_FRACTION
    return bool(np.any(centred & low))


def _check_frame_size(frame_size: Sequence[int]) -> tuple[int, int]:
    if len(frame_size) != 2 or min(int(frame_size[0]), int(frame_size[1])) <= 0:
        raise ValueError(f"frame_size must be (width, height) > 0, got {frame_size!r}")
    return int(frame_size[0]), int(frame_size[1])


def box_around(midpoint: tuple[float, float], rail_distance_px: float) -> tuple[int, int, int, int]:
    """The seed's box for midpoint m and rail distance d: side w = 2 d, m at w/4 above the bottom.

    Returns:
        (left, top, right, bottom), right/bottom exclusive; may lie partly outside the frame.
    """
    side = DISTANCE_FACTOR * rail_distance_px
    mx, my = midpoint
    return (
        int(mx - side / 2.0),
        int(my - (1.0 - MIDPOINT_FROM_BOTTOM) * side),
        int(mx + side / 2.0),
        int(my + MIDPOINT_FROM_BOTTOM * side),
    )


def boxes_along(
    points: np.ndarray,
    distances: np.ndarray,
    frame_size: tuple[int, int],
    *,
    min_side: float = MIN_SIDE_PX,
    shift_inside: bool = False,
) -> list[CropBox]:
    """Walk midpoints in order and accept crops by the seed rules (§1.3 steps 2–4).

    A crop at midpoint m with distance d is taken when its side 2 d ≥ `min_side`, m lies more than
    w/2 from the midpoint of the previously accepted crop (the first is always allowed) and the box
    lies fully inside the frame.

    Args:
        points: (N, 2) midpoints px, in walking order.
        distances: (N,) rail distances d px.
        frame_size: (W, H).
        min_side: smallest crop side in source px (seed `crop_width`, 128).
        shift_inside: not in the seed: a box that sticks out of the frame but is no larger than
            it is shifted inside instead of dropped (the midpoint then sits off its usual place).
            This lets a detector cover the near field, where the track is wide.
    """
    width, height = _check_frame_size(frame_size)
    boxes: list[CropBox] = []
    previous: np.ndarray | None = None
    for point, distance in zip(points, distances, strict=True):
        side = DISTANCE_FACTOR * float(distance)
        if side < min_side:
            continue
        if previous is not None and np.hypot(*(point - previous)) <= side / 2.0:
            continue
        left, top, right, bottom = box_around((float(point[0]), float(point[1])), float(distance))
        if left < 0 or top < 0 or right > width or bottom > height:
            if not shift_inside or right - left > width or bottom - top > height:
                continue
            dx = -left if left < 0 else min(0, width - right)
            dy = -top if top < 0 else min(0, height - bottom)
            left, right, top, bottom = left + dx, right + dx, top + dy, bottom + dy
        boxes.append(
            CropBox(left, top, right, bottom, (float(point[0]), float(point[1])), float(distance))
        )
        previous = point
    return boxes


def scaled_box(box: CropBox, factor: float, frame_size: tuple[int, int]) -> CropBox | None:
    """`box` with its side multiplied by `factor` about the same midpoint (not a seed rule).

    The midpoint keeps its place a quarter of the side above the bottom edge; factor 1 gives
    the seed's box back. A factor below 1 zooms in on the track (more of the crop is track),
    above 1 zooms out (the track's surroundings, other tracks and the curve ahead come in).

    Returns:
        The new box, or None when it would leave the frame or be empty.
    """
    width, height = _check_frame_size(frame_size)
    if factor <= 0:
        raise ValueError(f"crop scale factor must be > 0, got {factor}")
    left, top, right, bottom = box_around(box.midpoint, box.rail_distance_px * factor)
    if left < 0 or top < 0 or right > width or bottom > height or right <= left:
        return None
    return CropBox(left, top, right, bottom, box.midpoint, box.rail_distance_px)


def _pair_lines(pair: Any) -> tuple[Any, Any]:
    if hasattr(pair, "left") and hasattr(pair, "right"):
        return pair.left, pair.right
    if isinstance(pair, (tuple, list)) and len(pair) == 2:
        return pair[0], pair[1]
    raise ValueError(f"a rail pair needs .left/.right or (left, right), got {type(pair).__name__}")


def pair_midpoints(pair: Any) -> Midpoints:
    """`compute_midpoints` of a pair, oriented near -> far (largest y first).

    The seed walks pairs in file order; orienting them makes the first accepted crop the nearest one
    whatever order the annotation tool stored the points in.
    """
    left, right = _pair_lines(pair)
    mids = compute_midpoints(left, right)
    if len(mids.points) > 1 and mids.points[0, 1] < mids.points[-1, 1]:
        mids = Midpoints(
            mids.points[::-1],
            mids.distances[::-1],
            mids.short[::-1],
            mids.long[::-1],
            mids.left_is_long,
        )
    return mids


def crop_boxes_from_pairs(
    pairs: Iterable[Any],
    frame_size: tuple[int, int],
    *,
    min_side: float = MIN_SIDE_PX,
    main_only: bool = True,
    shift_inside: bool = False,
) -> list[CropBox]:
    """ROI crop boxes along rail pairs (seed §1.3).

    Args:
        pairs: rail pairs (``.left``/``.right`` (N, 2) px, or (left, right) tuples), e.g. the world
            renderer's ``rail_pairs(spec)`` or RailSem19 ``polyline-pair`` objects.
        frame_size: (W, H) of the frame.
        min_side: smallest crop side in source px.
        main_only: keep only pairs passing the seed's main-rail test (central third, bottom tenth).
        shift_inside: see `boxes_along`.

    Returns:
        Crop boxes over all kept pairs, in pair order then near -> far; the k-th box is the seed's
        crop number k of the frame.
    """
    frame_size = _check_frame_size(frame_size)
    boxes: list[CropBox] = []
    for pair in pairs:
        mids = pair_midpoints(pair)
        if main_only and not is_main_track(mids.points, frame_size):
            continue
        boxes.extend(
            boxes_along(
                mids.points,
                mids.distances,
                frame_size,
                min_side=min_side,
                shift_inside=shift_inside,
            )
        )
    return boxes


@dataclass(frozen=True)
class TrackProfile:
    """Per-row extent of the main track in a rail mask, bottom -> top.

    Attributes:
        rows: (N,) int row indices, decreasing (near -> far).
        centres: (N,) float64 x of the track centre per row.
        widths: (N,) float64 smoothed track width per row (px), the stand-in for d.
    """

    rows: np.ndarray
    centres: np.ndarray
    widths: np.ndarray


def _row_runs(row: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the runs of True in a 1-D bool array, stop exclusive."""
    padded = np.concatenate([[False], row, [False]])
    change = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(change[0::2].tolist(), change[1::2].tolist(), strict=True))


def main_track_profile(rail_mask: np.ndarray, *, min_area_px: int | None = None) -> TrackProfile:
    """Find the ego track in a rail mask and measure its extent row by row.

    The track is the 8-connected component whose lowest pixel lies nearest the bottom centre of the
    image (it need not touch the bottom edge). From its lowest row upwards, one run of that
    component is followed per row: the run nearest the centre first, then the run overlapping the
    previous one. Where a switch or an adjacent track merges into the run, the run suddenly widens;
    such rows keep the expected width and the centre nearest the previous one, so the measurement
    stays on the ego track.

    Approximation: the width of the run is the outer extent of the two rail heads, about one rail
    head (~5 %) more than the seed's d between rail-head centre lines, and, like the seed's d, it is
    measured horizontally, so it grows on sharp curves.

    Args:
        rail_mask: (H, W) {0, 1} (any non-zero counts).
        min_area_px: components smaller than this are ignored as specks (default
            max(20, 1e-4 H W)).

    Returns:
        TrackProfile; empty arrays when the mask has no usable component.
    """
    import cv2

    mask = np.asarray(rail_mask)
    if mask.ndim != 2:
        raise ValueError(f"rail mask must be (H, W), got shape {mask.shape}")
    height, width = mask.shape
    empty = TrackProfile(np.zeros(0, int), np.zeros(0), np.zeros(0))
    binary = (mask > 0).astype(np.uint8)
    if not binary.any():
        return empty
    count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    min_area = max(20, int(1e-4 * height * width)) if min_area_px is None else int(min_area_px)
    best_id, best_score = -1, np.inf
    for comp in range(1, count):
        if stats[comp, cv2.CC_STAT_AREA] < min_area:
            continue
        bottom = stats[comp, cv2.CC_STAT_TOP] + stats[comp, cv2.CC_STAT_HEIGHT] - 1
        xs = np.flatnonzero(labels[bottom] == comp)
        x_near = xs[np.argmin(np.abs(xs - width / 2.0))]
        score = abs(x_near - width / 2.0) / width + (height - 1 - bottom) / height
        if score < best_score:
            best_id, best_score = comp, score
    if best_id < 0:
        return empty
    component = labels == best_id
    top = stats[best_id, cv2.CC_STAT_TOP]
    bottom = top + stats[best_id, cv2.CC_STAT_HEIGHT] - 1

    rows, centres, widths = [], [], []
    prev: tuple[float, float] | None = None  # (left, right) of the previous chosen run
    expected: float | None = None
    for y in range(bottom, top - 1, -1):
        runs = _row_runs(component[y])
        if not runs:
            break
        if prev is None:
            start, stop = min(runs, key=lambda r: abs((r[0] + r[1] - 1) / 2.0 - width / 2.0))
        else:
            # 8-connectivity: a continuing run overlaps the previous one or touches it diagonally.
            touching = [r for r in runs if r[0] <= prev[1] + 1 and r[1] >= prev[0] - 1]
            if not touching:
                break
            start, stop = max(touching, key=lambda r: min(r[1], prev[1]) - max(r[0], prev[0]))
        run_width = float(stop - start)
        centre = (start + stop) / 2.0
        if expected is not None and run_width > 1.15 * expected + 2.0:
            # A merge: keep the expected width, slide the centre as little as the run allows.
            previous_centre = (prev[0] + prev[1]) / 2.0
            half = expected / 2.0
            centre = float(np.clip(previous_centre, start + half, stop - half))
            run_width = expected
        rows.append(y)
        centres.append(centre)
        widths.append(run_width)
        expected = run_width if expected is None else 0.7 * expected + 0.3 * run_width
        prev = (centre - run_width / 2.0, centre + run_width / 2.0)
    widths_arr = np.asarray(widths, dtype=np.float64)
    if len(widths_arr) >= 3:
        from scipy.ndimage import median_filter

        widths_arr = median_filter(widths_arr, size=min(9, len(widths_arr)), mode="nearest")
    return TrackProfile(np.asarray(rows, dtype=int), np.asarray(centres, np.float64), widths_arr)


def crop_boxes_from_mask(
    rail_mask: np.ndarray, *, min_side: float = MIN_SIDE_PX, shift_inside: bool = False
) -> list[CropBox]:
    """ROI crop boxes along the main track of a rail mask, without polylines.

    Each row of the ego track (see `main_track_profile`) gives a midpoint (run centre, row) and a
    rail distance (run width); the seed's crop rules then apply as for polylines.

    Args:
        rail_mask: (H, W) {0, 1}.
        min_side: smallest crop side in source px (the detector goes down to ~48 for the far field).
        shift_inside: see `boxes_along`.

    Returns:
        Crop boxes near -> far; [] for an empty mask.
    """
    profile = main_track_profile(rail_mask)
    if len(profile.rows) == 0:
        return []
    points = np.stack([profile.centres, profile.rows.astype(np.float64)], axis=1)
    height, width = np.asarray(rail_mask).shape
    return boxes_along(
        points, profile.widths, (width, height), min_side=min_side, shift_inside=shift_inside
    )


def _out_size(out: int | tuple[int, int]) -> tuple[int, int]:
    size = (int(out), int(out)) if np.isscalar(out) else (int(out[0]), int(out[1]))
    if min(size) <= 0:
        raise ValueError(f"output size must be positive, got {out!r}")
    return size


def cut_crop(
    image: np.ndarray,
    box: CropBox | Sequence[int],
    out: int | tuple[int, int] = 224,
    *,
    nearest: bool = False,
    antialias: bool = True,
) -> np.ndarray:
    """Cut a box out of an image or mask and resize it.

    Args:
        image: (H, W) or (H, W, C) array (uint8 image, mask or label).
        box: a CropBox or (left, top, right, bottom), right/bottom exclusive; parts outside the
            image are filled with 0.
        out: output side, or (w, h).
        nearest: nearest-neighbour resampling, for masks and labels (values are kept exactly).
        antialias: images only: area averaging when shrinking (the seed used plain bilinear, which
            aliases ballast and sleepers on 1000 -> 224 shrinks, §12.9); bilinear when enlarging.

    Returns:
        (h, w) or (h, w, C) array of the input dtype.
    """
    import cv2

    left, top, right, bottom = box.box if isinstance(box, CropBox) else (int(v) for v in box)
    if right <= left or bottom <= top:
        raise ValueError(f"empty crop box {(left, top, right, bottom)}")
    arr = np.asarray(image)
    height, width = arr.shape[:2]
    if left >= 0 and top >= 0 and right <= width and bottom <= height:
        patch = arr[top:bottom, left:right]
    else:
        patch = np.zeros((bottom - top, right - left, *arr.shape[2:]), dtype=arr.dtype)
        x0, y0, x1, y1 = max(left, 0), max(top, 0), min(right, width), min(bottom, height)
        if x1 > x0 and y1 > y0:
            patch[y0 - top : y1 - top, x0 - left : x1 - left] = arr[y0:y1, x0:x1]
    size = _out_size(out)
    if patch.shape[1] == size[0] and patch.shape[0] == size[1]:
        return np.ascontiguousarray(patch)
    if nearest:
        # INTER_NEAREST_EXACT samples pixel centres; plain INTER_NEAREST is shifted by half a pixel.
        interpolation = cv2.INTER_NEAREST_EXACT
    elif antialias and patch.shape[1] > size[0]:
        interpolation = cv2.INTER_AREA
    else:
        interpolation = cv2.INTER_LINEAR
    resized = cv2.resize(np.ascontiguousarray(patch), size, interpolation=interpolation)
    if arr.ndim == 3 and resized.ndim == 2:
        resized = resized[..., None]
    return resized
