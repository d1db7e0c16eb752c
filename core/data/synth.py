"""Dataset generators behind ``python -m core data synth|fishy|crops``.

* `write_synth_frames`: full world frames with exact rail masks and a JSON record; with an
  obstacle fraction, a whole-frame evaluation set in the folder format.
* `write_world_crops`: obstacle-free 224 rail crops along main and side tracks (training positives).
* `write_fishy`: an evaluation set of 224 crops: n crops with a pasted obstacle and their n clean
  twins. Fast because nothing renders a full frame: the obstacle's place on the track is decided in
  frame coordinates first, then only the one crop window holding it is rendered (a 224 x 224 render)
  and the obstacle is pasted at crop scale (the crop side is 2 d, so 1 m is ~75 px in every crop).
* `write_railsem19_crops` / `write_fishy_railsem19`: the same for users with RailSem19 (and
  PascalVOC): full-frame pasting as the seed, then the same crop function.
* `make_demo_frame`: one full frame with a pasted obstacle, for the app's samples.

Naming of FishyRails sets: ``fFFFFFF_KK`` holds the obstacle, ``cFFFFFF_KK`` is its clean twin (the
same crop rendered without it); FFFFFF is the frame number (world) or ``rsNNNNN`` (RailSem19) and KK
the crop number within the frame (seed §1.3 numbering). A crop counts as a positive only if it holds
at least max(`min_obstacle_px`, `min_rail_fraction` x rail pixels) obstacle pixels on the rails;
its box is the bounding box of those in-rail obstacle pixels (seed §7.3). Every output folder gets a
``stats.json``; FishyRails folders also an ``index.json`` with one record per pair.

Randomness: generators seeded once from `seed` (per frame for FishyRails, see `write_fishy`); the
same seed gives byte-identical files.
"""

from __future__ import annotations

import itertools
import json
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.data.crops import (
    CropBox,
    crop_boxes_from_pairs,
    cut_crop,
    is_main_track,
    pair_midpoints,
    scaled_box,
)
from core.data.fishyrails import OBSTACLE_LABEL, PasteConfig, fishy_frame, paste_obstacle
from core.data.folder import Sample, bbox, write_sample
from core.data.parallel import item_rng, ordered_map

SEED_SPACE = 2**31 - 1
MAX_EMPTY_FRAMES = 200  # frames in a row without a usable crop before giving up


def world_renderer():
    """The world renderer (imported lazily: another part of the package)."""
    from core.world.render import rail_pairs, render
    from core.world.scene import sample_scene

    return sample_scene, render, rail_pairs


def _write_json(path: Path, payload: Any) -> None:
    from core.io.images import write_text

    write_text(path, json.dumps(payload, indent=2, sort_keys=True) + "\n")


def _pairs_json(pairs) -> list[dict[str, Any]]:
    return [
        {
            "left": np.asarray(p.left, float).round(3).tolist(),
            "right": np.asarray(p.right, float).round(3).tolist(),
            "is_main": bool(getattr(p, "is_main", False)),
        }
        for p in pairs
    ]


def _check_n(n: int) -> int:
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return int(n)


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    width, height = int(size[0]), int(size[1])
    if width < 64 or height < 64:
        raise ValueError(f"frame size must be at least 64x64, got {width}x{height}")
    return width, height


# -- full frames ------------------------------------------------------------------------------


def write_synth_frames(
    out_dir: str | Path,
    n: int,
    seed: int,
    *,
    size: tuple[int, int] = (1920, 1080),
    world_style: str = "train",
    obstacle_fraction: float = 0.0,
    bank=None,
    min_obstacle_px: int = 100,
    attempts: int = 6,
) -> dict[str, Any]:
    """Render `n` full world frames: NAME.png, NAME_mask.png (0/1) and NAME.json.

    NAME.json holds the scene record (``SceneSpec.to_json()``), the rail pairs (frame px) and the
    seed-§1.3 crop boxes of the main track. Names are ``s000000``, ``s000001``, ...
    `world_style` is `sample_scene`'s ("train", or "heldout" for a held-out-style set).

    With `obstacle_fraction` > 0 the folder is a whole-frame evaluation set in the folder format:
    each frame, with that probability, gets one obstacle pasted on its main track (full-frame
    FishyRails pasting, `fishy_frame`) and every frame gets NAME.txt (flag and the box of the
    in-rail obstacle pixels, as FishyRails crops) and, with an obstacle, NAME_obstacle.png.
    NAME_mask.png stays the obstacle-free rail mask. A paste with fewer than `min_obstacle_px`
    in-rail pixels is retried `attempts` times; a frame where none succeeds stays clean (counted
    in ``stats.json``). The scenes do not depend on `obstacle_fraction`: the pastes draw from a
    generator of their own, seeded (seed, frame).

    Args:
        out_dir: output folder.
        n: number of frames.
        seed: the one seed.
        size: (W, H) px.
        world_style: "train" or "heldout".
        obstacle_fraction: probability in [0, 1] that a frame gets an obstacle.
        bank: the `ObstacleBank` pasted from (default `ObstacleBank.default(seed)`, as
            ``core data fishy``).
        min_obstacle_px: in-rail obstacle pixels a paste needs.
        attempts: pasting tries per frame.

    Returns:
        The stats written to ``stats.json``.
    """
    from core.io.images import write_png

    if not 0.0 <= obstacle_fraction <= 1.0:
        raise ValueError(f"obstacle_fraction must be in [0, 1], got {obstacle_fraction}")
    if min_obstacle_px < 1 or attempts < 1:
        raise ValueError(
            f"min_obstacle_px and attempts must be >= 1, got {min_obstacle_px}, {attempts}"
        )
    sample_scene, render, rail_pairs = world_renderer()
    n, (width, height) = _check_n(n), _check_size(size)
    out = Path(out_dir)
    rng = np.random.default_rng(seed)
    if obstacle_fraction > 0 and bank is None:
        from core.world.obstacles import ObstacleBank

        bank = ObstacleBank.default(int(seed), px_per_m=110.0)
    rail_fraction = []
    n_crops = n_obstacles = n_missed = 0
    for i in range(n):
        name = f"s{i:06d}"
        spec = sample_scene(
            int(rng.integers(SEED_SPACE)), width=width, height=height, style=world_style
        )
        rendered = render(spec)
        pairs = rail_pairs(spec)
        boxes = crop_boxes_from_pairs(pairs, (width, height))
        rail_mask = rendered.rail_mask.astype(np.uint8)
        record = {
            "scene": spec.to_json(),
            "pairs": _pairs_json(pairs),
            "crops": [b.to_json() for b in boxes],
        }
        if obstacle_fraction > 0:
            paste_rng = np.random.default_rng([int(seed), i])
            fishy = None
            if paste_rng.random() < obstacle_fraction:
                fishy = _paste_on_frame(
                    rendered.image, rail_mask, pairs, bank, paste_rng, min_obstacle_px, attempts
                )
                n_missed += fishy is None
            image, obstacle, inside = rendered.image, None, None
            if fishy is not None:
                image = fishy.image
                obstacle = (fishy.label == OBSTACLE_LABEL).astype(np.uint8)
                inside = (obstacle > 0) & (rail_mask > 0)
                record["obstacles"] = _obstacle_records(fishy)
                n_obstacles += 1
            box = None if inside is None else bbox(inside)
            write_sample(out, Sample(name, image, rail_mask, obstacle, box is not None, box))
        else:
            write_png(out / f"{name}.png", rendered.image)
            write_png(out / f"{name}_mask.png", rail_mask)
        _write_json(out / f"{name}.json", record)
        rail_fraction.append(float(rendered.rail_mask.mean()))
        n_crops += len(boxes)
    stats = {
        "kind": "synth",
        "seed": int(seed),
        "world_style": world_style,
        "frames": n,
        "size": [width, height],
        "mean_rail_fraction": float(np.mean(rail_fraction)),
        "main_track_crops": n_crops,
    }
    if obstacle_fraction > 0:
        stats |= {
            "obstacle_fraction": float(obstacle_fraction),
            "frames_with_obstacle": n_obstacles,
            "pastes_failed": n_missed,
            "min_obstacle_px": int(min_obstacle_px),
        }
    _write_json(out / "stats.json", stats)
    return stats


def _paste_on_frame(image, rail_mask, pairs, bank, rng, min_obstacle_px: int, attempts: int):
    """`fishy_frame` until an obstacle covers `min_obstacle_px` rail pixels, else None."""
    for _ in range(attempts):
        fishy = fishy_frame(image, rail_mask, pairs, bank, rng)
        if fishy is None:  # no candidate position on this frame's main track
            return None
        if int(((fishy.label == OBSTACLE_LABEL) & (rail_mask > 0)).sum()) >= min_obstacle_px:
            return fishy
    return None


def _obstacle_records(fishy) -> list[dict[str, Any]]:
    """JSON-ready records of a FishyFrame's pasted obstacles."""
    return [
        {
            "category": p.category,
            "box": list(p.box) if p.box else None,
            "foot_xy": list(p.foot_xy),
            "size_px": list(p.size_px),
        }
        for p in fishy.pasted
    ]


# -- training positives -----------------------------------------------------------------------


def _world_frame_crops(job: tuple[int, ...]) -> list[tuple[Sample, float]]:
    """(crop, crop side in frame px) of world frame `frame` of a crop set (pure, for workers)."""
    seed, frame, width, height, out, max_per_frame, min_side = job
    sample_scene, render, rail_pairs = world_renderer()
    rng = item_rng(seed, frame)
    spec = sample_scene(int(rng.integers(SEED_SPACE)), width=width, height=height)
    boxes = crop_boxes_from_pairs(
        rail_pairs(spec), (width, height), min_side=min_side, main_only=False
    )
    take = min(max_per_frame, len(boxes))
    samples = []
    for k in sorted(int(i) for i in rng.choice(len(boxes), size=take, replace=False)):
        rendered = render(spec, window=boxes[k].box, out_size=(out, out))
        mask = rendered.rail_mask.astype(np.uint8)
        sample = Sample(f"w{frame:06d}_{k:02d}", rendered.image, mask, None, False, None)
        samples.append((sample, float(boxes[k].width)))
    return samples


def write_world_crops(
    out_dir: str | Path,
    n: int,
    seed: int,
    *,
    out: int = 224,
    size: tuple[int, int] = (1920, 1080),
    max_per_frame: int = 4,
    min_side: int = 128,
    workers: int = 1,
) -> list[Path]:
    """Write `n` obstacle-free rail crops along main *and* side tracks (folder format, flag 0).

    Each frame contributes at most `max_per_frame` of its seed-§1.3 crops (drawn at random), so the
    set spans at least n / max_per_frame scenes. Only the crop windows are rendered. Names:
    ``wFFFFFF_KK``. Frame f is a pure function of (seed, f), so `workers` processes write the same
    files as one.

    Returns:
        Paths of the written images, in order.
    """
    n, (width, height) = _check_n(n), _check_size(size)
    if max_per_frame < 1:
        raise ValueError(f"max_per_frame must be >= 1, got {max_per_frame}")
    root = Path(out_dir)
    paths: list[Path] = []
    frames, empty, sides, rail = 0, 0, [], []
    jobs = ((seed, f, width, height, out, max_per_frame, min_side) for f in itertools.count())
    for samples in ordered_map(_world_frame_crops, jobs, workers):
        frames += 1
        empty = 0 if samples else empty + 1
        if empty > MAX_EMPTY_FRAMES:
            raise ValueError(f"{empty} world frames in a row gave no rail crop")
        for sample, side in samples[: n - len(paths)]:
            paths.append(write_sample(root, sample))
            sides.append(side)
            rail.append(float(sample.rail_mask.mean()))
        if len(paths) >= n:
            break
    _write_json(
        root / "stats.json",
        {
            "kind": "world_crops",
            "seed": int(seed),
            "crops": len(paths),
            "frames": frames,
            "size": [width, height],
            "out": out,
            "max_per_frame": max_per_frame,
            "mean_side_px": float(np.mean(sides)),
            "mean_rail_fraction": float(np.mean(rail)),
        },
    )
    return paths


# -- FishyRails evaluation sets ---------------------------------------------------------------


@dataclass
class FishyStats:
    """Counts and sizes of a FishyRails set (also written to stats.json).

    Attributes:
        positives: crops with an obstacle (flag 1); clean: their clean twins (flag 0).
        frames: frames visited; rejected: pasting attempts with too few in-rail obstacle pixels.
        mean_obstacle_px / mean_in_rail_px: mean label-2 pixels per positive, all / on the rails.
        mean_box_area_px: mean area of the in-rail box.
        mean_rail_px: mean rail pixels per crop.
        categories / groups: how often each was pasted in a positive.
    """

    positives: int = 0
    clean: int = 0
    frames: int = 0
    rejected: int = 0
    mean_obstacle_px: float = 0.0
    mean_in_rail_px: float = 0.0
    mean_box_area_px: float = 0.0
    mean_rail_px: float = 0.0
    categories: dict[str, int] = field(default_factory=dict)
    groups: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class _FishyWriter:
    """Shared bookkeeping of the world and RailSem19 FishyRails writers."""

    def __init__(self, root: Path, min_obstacle_px: int, min_rail_fraction: float) -> None:
        self.root = root
        self.min_obstacle_px = min_obstacle_px
        self.min_rail_fraction = min_rail_fraction
        self.stats = FishyStats()
        self.index: list[dict[str, Any]] = []
        self.scene_errors: list[str] = []
        self._obstacle_px: list[int] = []
        self._in_rail_px: list[int] = []
        self._box_area: list[int] = []
        self._rail_px: list[int] = []
        self._categories: Counter[str] = Counter()
        self._groups: Counter[str] = Counter()

    def in_rail(self, label: np.ndarray, rail_mask: np.ndarray) -> np.ndarray | None:
        """In-rail obstacle pixels, or None when too few for a positive."""
        inside = (label == OBSTACLE_LABEL) & (rail_mask > 0)
        needed = max(self.min_obstacle_px, self.min_rail_fraction * float(rail_mask.sum()))
        return inside if inside.sum() >= needed else None

    def write_pair(
        self, stem: str, fishy_image, clean_image, rail_mask, label, inside, record: dict
    ) -> None:
        rail_mask = (rail_mask > 0).astype(np.uint8)
        obstacle = (label == OBSTACLE_LABEL).astype(np.uint8)
        box = bbox(inside)
        write_sample(self.root, Sample(f"f{stem}", fishy_image, rail_mask, obstacle, True, box))
        write_sample(self.root, Sample(f"c{stem}", clean_image, rail_mask, None, False, None))
        self.stats.positives += 1
        self.stats.clean += 1
        self._obstacle_px.append(int(obstacle.sum()))
        self._in_rail_px.append(int(inside.sum()))
        self._box_area.append(int((box[2] - box[0]) * (box[3] - box[1])))
        self._rail_px.append(int(rail_mask.sum()))
        self._categories[record.get("category", "?")] += 1
        self._groups[record.get("group", "?")] += 1
        self.index.append({"fishy": f"f{stem}", "clean": f"c{stem}", "box": list(box), **record})

    def finish(self, extra: dict[str, Any]) -> FishyStats:
        s = self.stats
        if self._obstacle_px:
            s.mean_obstacle_px = float(np.mean(self._obstacle_px))
            s.mean_in_rail_px = float(np.mean(self._in_rail_px))
            s.mean_box_area_px = float(np.mean(self._box_area))
            s.mean_rail_px = float(np.mean(self._rail_px))
        s.categories = dict(sorted(self._categories.items()))
        s.groups = dict(sorted(self._groups.items()))
        errors = {"scene_errors": self.scene_errors} if self.scene_errors else {}
        _write_json(self.root / "stats.json", {**extra, **s.to_json(), **errors})
        _write_json(self.root / "index.json", self.index)
        return s


def _main_midpoints(pairs, frame_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    points, distances = [], []
    for pair in pairs:
        mids = pair_midpoints(pair)
        if is_main_track(mids.points, frame_size):
            points.append(mids.points)
            distances.append(mids.distances)
    if not points:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(points), np.concatenate(distances)


def _foot_candidates(box: CropBox, points: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Indices of main-track midpoints where an obstacle standing in `box` would be seen."""
    if len(points) == 0:
        return np.zeros(0, int)
    x, y = points[:, 0], points[:, 1]
    ok = (x >= box.left) & (x < box.right) & (y >= box.top + 0.25 * box.height) & (y < box.bottom)
    return np.flatnonzero(ok & (distances > 0))


@dataclass(frozen=True)
class _FishyJob:
    """Everything a worker needs to turn frame number i into obstacle crops."""

    seed: int
    size: tuple[int, int]
    out: int
    obstacles_per_frame: int
    attempts: int
    min_obstacle_px: int
    min_rail_fraction: float
    config: PasteConfig | None
    world_style: str = "train"
    crop_scale: tuple[float, float] = (1.0, 1.0)


@dataclass
class _FramePositives:
    frame: int
    positives: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]]
    rejected: int = 0
    error: str | None = None


_WORKER: dict[str, Any] = {}


def _init_worker(job: _FishyJob, bank) -> None:
    from core.world.obstacles import ObstacleBank

    _WORKER["job"] = job
    # 110 px/m: crops show 1 m as ~75 px (up to ~100 with the width jitter); drawing finer is waste.
    _WORKER["bank"] = bank if bank is not None else ObstacleBank.default(job.seed, px_per_m=110.0)


def _fishy_frame_positives(frame: int) -> _FramePositives:
    """Obstacle crops of world frame `frame`, all drawn from a generator seeded (seed, frame)."""
    job: _FishyJob = _WORKER["job"]
    bank = _WORKER["bank"]
    sample_scene, render, rail_pairs = world_renderer()
    width, height = job.size
    rng = np.random.default_rng([job.seed, frame])
    result = _FramePositives(frame, [])
    scene_seed = int(rng.integers(SEED_SPACE))
    try:
        spec = sample_scene(scene_seed, width=width, height=height, style=job.world_style)
        pairs = rail_pairs(spec)
    except ValueError as err:
        # A scene the world cannot build is skipped (and reported), not fatal for the set.
        result.error = f"scene {scene_seed}: {err}"
        return result
    boxes = crop_boxes_from_pairs(pairs, (width, height))
    points, distances = _main_midpoints(pairs, (width, height))
    usable = [k for k, b in enumerate(boxes) if len(_foot_candidates(b, points, distances))]
    if not usable:
        return result
    take = min(job.obstacles_per_frame, len(usable))
    for k in sorted(int(usable[i]) for i in rng.choice(len(usable), size=take, replace=False)):
        box = boxes[k]
        if job.crop_scale != (1.0, 1.0):
            low, high = np.log(job.crop_scale)
            zoomed = scaled_box(box, float(np.exp(rng.uniform(low, high))), (width, height))
            if zoomed is not None and len(_foot_candidates(zoomed, points, distances)):
                box = zoomed
        clean = render(spec, window=box.box, out_size=(job.out, job.out))
        rail_mask = (clean.rail_mask > 0).astype(np.uint8)
        paste = _CropPaste(box, points, distances, (width, height), job)
        hit, rejected = paste.into(clean.image, rail_mask, bank, rng)
        result.rejected += rejected
        if hit is not None:
            pasted, inside, record = hit
            record = {
                "frame": frame,
                "crop": k,
                "scene_seed": scene_seed,
                "world_style": job.world_style,
                "crop_box": list(box.box),
                **record,
            }
            stem = f"{frame:06d}_{k:02d}"
            result.positives.append(
                (stem, pasted.image, clean.image, rail_mask, pasted.label, inside, record)
            )
    return result


@dataclass(frozen=True)
class _CropPaste:
    """Paste one obstacle into a crop, standing on the main track (shared by world and own frames).

    Attributes:
        box: the crop's box in frame px.
        points: (N, 2) main-track midpoints in frame px; distances: (N,) rail distance there, px.
        frame_size: (width, height) of the frame.
        job: attempts, positive rule and paste config (a `_FishyJob`; its `out` is the crop side).
        far_bias: foot points are drawn with probability proportional to distance^-far_bias
            (0: every point alike).
    """

    box: CropBox
    points: np.ndarray
    distances: np.ndarray
    frame_size: tuple[int, int]
    job: _FishyJob
    far_bias: float = 0.0

    def into(
        self, image: np.ndarray, rail_mask: np.ndarray, bank, rng: np.random.Generator
    ) -> tuple[tuple[Any, np.ndarray, dict[str, Any]] | None, int]:
        """Up to ``job.attempts`` draws of a foot point and an obstacle until one passes the rule.

        Args:
            image: (out, out, 3) uint8 clean crop.
            rail_mask: (out, out) uint8 {0, 1}, the crop's rail mask.
            bank: the `ObstacleBank` drawn from.
            rng: the generator of every draw.

        Returns:
            ((pasted, in-rail obstacle pixels, record) or None, rejected attempts).
        """
        job, box = self.job, self.box
        scale = box.width / job.out  # frame px per crop px
        feet = _foot_candidates(box, self.points, self.distances)
        needed = max(job.min_obstacle_px, job.min_rail_fraction * float(rail_mask.sum()))
        rejected = 0
        if self.far_bias:
            weights = self.distances[feet] ** -self.far_bias
            weights /= weights.sum()
        for _ in range(job.attempts):
            if self.far_bias:
                j = int(feet[int(rng.choice(len(feet), p=weights))])
            else:  # the seed's uniform draw, and its random stream
                j = int(feet[int(rng.integers(len(feet)))])
            mx, my = self.points[j]
            obstacle = bank.sample(rng)
            pasted = paste_obstacle(
                image,
                rail_mask,
                midpoint_xy=((mx - box.left) / scale, (my - box.top) / scale),
                rail_distance_px=float(self.distances[j]) / scale,
                obstacle=obstacle,
                rng=rng,
                frame_size=self.frame_size,
                frame_offset=(box.left, box.top),
                frame_scale=scale,
                config=job.config,
            )
            inside = (pasted.label == OBSTACLE_LABEL) & (rail_mask > 0)
            if inside.sum() >= needed:
                record = {
                    "category": obstacle.category,
                    "group": obstacle.group,
                    "source": obstacle.source,
                    "foot_frame_xy": [float(mx), float(my)],
                    "rail_distance_px": float(self.distances[j]),
                }
                return (pasted, inside, record), rejected
            rejected += 1
        return None, rejected


def write_fishy(
    out_dir: str | Path,
    n: int,
    seed: int,
    *,
    obstacles_per_frame: int = 1,
    size: tuple[int, int] = (1920, 1080),
    out: int = 224,
    bank=None,
    min_obstacle_px: int = 100,
    min_rail_fraction: float = 0.01,
    attempts: int = 6,
    config: PasteConfig | None = None,
    workers: int = 1,
    world_style: str = "train",
    crop_scale: tuple[float, float] = (1.0, 1.0),
) -> FishyStats:
    """Write `n` world crops with a pasted obstacle and their `n` clean twins (folder format).

    Per frame, up to `obstacles_per_frame` of its main-track crops get one obstacle each: a foot
    point is drawn among the main-track midpoints inside the crop's lower three quarters, the crop
    window is rendered at `out` x `out`, and the obstacle is pasted there at crop scale with the
    frame geometry (`frame_offset`, `frame_scale`) so the zoom/depth blur match the full frame.
    A paste with too few in-rail pixels is retried (`attempts` times) and otherwise dropped.

    Frame i draws everything from a generator seeded with (seed, i), so frames are independent:
    the output is byte-identical whatever `workers` is; frames are consumed in order until n
    positives are written.

    Args:
        out_dir: output folder.
        n: number of obstacle crops (and of clean twins).
        seed: the one seed.
        obstacles_per_frame: obstacle crops drawn per frame (distinct crops).
        size: (W, H) of the world frames.
        out: crop side in px.
        bank: an ObstacleBank (default `ObstacleBank.default(seed)`).
        min_obstacle_px: a positive needs at least this many in-rail obstacle pixels ...
        min_rail_fraction: ... and at least this fraction of the crop's rail pixels.
        attempts: pasting tries per crop.
        config: PasteConfig.
        workers: processes rendering frames in parallel (1 = in this process).
        world_style: "train" (the training world) or "heldout" (`sample_scene(..., style=)`:
            the held-out ballast palette, embedded surface and weather; a held-out-style set).
        crop_scale: (low, high): each crop's side is the seed's 2 d times a factor drawn
            log-uniform in this range about the same midpoint (`core.data.crops.scaled_box`;
            kept at 1 where the bigger box would leave the frame). (1, 1), the default, is the
            seed's rule; `python -m core data fishy` draws (0.7, 2.4) so that, as in real
            crops, anything from a close-up of the track to a crop that is mostly surroundings
            occurs.

    Returns:
        FishyStats (also in stats.json).
    """
    n, (width, height) = _check_n(n), _check_size(size)
    from core.world.scene import WORLD_STYLES

    if world_style not in WORLD_STYLES:  # here, not only in the workers: fail before rendering
        raise ValueError(f"world_style must be one of {WORLD_STYLES}, got {world_style!r}")
    if obstacles_per_frame < 1:
        raise ValueError(f"obstacles_per_frame must be >= 1, got {obstacles_per_frame}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    crop_scale = (float(crop_scale[0]), float(crop_scale[1]))
    if not 0 < crop_scale[0] <= crop_scale[1]:
        raise ValueError(f"crop_scale must be 0 < low <= high, got {crop_scale}")
    job = _FishyJob(
        int(seed),
        (width, height),
        out,
        obstacles_per_frame,
        attempts,
        min_obstacle_px,
        min_rail_fraction,
        config,
        world_style,
        crop_scale,
    )
    writer = _FishyWriter(Path(out_dir), min_obstacle_px, min_rail_fraction)
    if bank is None:
        from core.world.obstacles import ObstacleBank

        # Drawn once here; forked workers share it instead of each drawing their own.
        bank = ObstacleBank.default(int(seed), px_per_m=110.0)
    results = ordered_map(
        _fishy_frame_positives,
        itertools.count(),
        workers,
        initializer=_init_worker,
        initargs=(job, bank),
    )
    frames_used, empty = 0, 0
    try:
        for result in results:
            frames_used = result.frame + 1
            writer.stats.rejected += result.rejected
            if result.error:
                writer.scene_errors.append(result.error)
            empty = 0 if result.positives else empty + 1
            if empty > MAX_EMPTY_FRAMES:
                raise ValueError(f"{empty} world frames in a row gave no obstacle crop")
            for (
                stem,
                fishy_image,
                clean_image,
                rail_mask,
                label,
                inside,
                record,
            ) in result.positives[: n - writer.stats.positives]:
                writer.write_pair(stem, fishy_image, clean_image, rail_mask, label, inside, record)
            if writer.stats.positives >= n:
                break
    finally:
        results.close()
        _WORKER.clear()
    writer.stats.frames = frames_used
    return writer.finish(
        {
            "kind": "fishy",
            "source": "world",
            "seed": int(seed),
            "out": out,
            "size": [width, height],
            "obstacles_per_frame": obstacles_per_frame,
            "min_obstacle_px": min_obstacle_px,
            "min_rail_fraction": min_rail_fraction,
            "world_style": world_style,
        }
    )


# -- RailSem19 (+ PascalVOC) ------------------------------------------------------------------


def write_railsem19_crops(
    root: str | Path,
    out_dir: str | Path,
    *,
    start: str | None = "rs00000",
    end: str | None = "rs07499",
    out: int = 224,
    min_side: int = 128,
    max_frames: int | None = None,
) -> dict[str, Any]:
    """RailSem19Cropped: seed-§1.3 crops of the main track of each frame, folder format (flag 0).

    Names: ``rsNNNNN_KK``. The default name range is the seed's training range.
    """
    from core.data.railsem19 import RailSem19

    dataset = RailSem19(root, start=start, end=end)
    out_root = Path(out_dir)
    n_frames, n_crops = 0, 0
    for frame in dataset.frames():
        if max_frames is not None and n_frames >= max_frames:
            break
        n_frames += 1
        for k, box in enumerate(
            crop_boxes_from_pairs(frame.pairs, frame.frame_size, min_side=min_side)
        ):
            image = cut_crop(frame.image, box, out)
            mask = cut_crop(frame.rail_mask, box, out, nearest=True)
            write_sample(out_root, Sample(f"{frame.name}_{k:02d}", image, mask, None, False, None))
            n_crops += 1
    stats = {
        "kind": "railsem19_crops",
        "frames": n_frames,
        "crops": n_crops,
        "out": out,
        "range": [start, end],
    }
    _write_json(out_root / "stats.json", stats)
    return stats


def write_fishy_railsem19(
    root: str | Path,
    out_dir: str | Path,
    *,
    voc: str | Path | None = None,
    bank=None,
    seed: int = 1,
    start: str | None = "rs07500",
    end: str | None = "rs08499",
    obstacles_per_frame: int = 1,
    out: int = 224,
    max_frames: int | None = None,
    min_obstacle_px: int = 100,
    min_rail_fraction: float = 0.01,
    config: PasteConfig | None = None,
) -> FishyStats:
    """FishyRails from RailSem19: full-frame pasting (seed §1.4), then the seed-§1.3 crops.

    Obstacles come from `bank` if given, else PascalVOC when `voc` is given, else the procedural +
    bundled bank.
    Every main-track crop whose in-rail obstacle pixels pass the positive rule is written as
    ``frsNNNNN_KK`` with its clean twin ``crsNNNNN_KK`` (the same box of the untouched frame).
    """
    from core.data.railsem19 import RailSem19
    from core.world.obstacles import ObstacleBank

    dataset = RailSem19(root, start=start, end=end)
    rng = np.random.default_rng(seed)
    if bank is None:
        bank = ObstacleBank.from_voc(voc) if voc is not None else ObstacleBank.default(seed)
    writer = _FishyWriter(Path(out_dir), min_obstacle_px, min_rail_fraction)
    n_frames = 0
    for frame in dataset.frames():
        if max_frames is not None and n_frames >= max_frames:
            break
        n_frames += 1
        fishy = fishy_frame(
            frame.image,
            frame.rail_mask,
            frame.pairs,
            bank,
            rng,
            n_obstacles=obstacles_per_frame,
            config=config,
        )
        if fishy is None:
            continue
        for k, box in enumerate(crop_boxes_from_pairs(frame.pairs, frame.frame_size)):
            label = cut_crop(fishy.label, box, out, nearest=True)
            mask = cut_crop(frame.rail_mask, box, out, nearest=True)
            inside = writer.in_rail(label, mask)
            if inside is None:
                continue
            record = {
                "frame": frame.name,
                "crop": k,
                "crop_box": list(box.box),
                "category": fishy.pasted[0].category,
            }
            writer.write_pair(
                f"{frame.name}_{k:02d}",
                cut_crop(fishy.image, box, out),
                cut_crop(frame.image, box, out),
                mask,
                label,
                inside,
                record,
            )
    writer.stats.frames = n_frames
    return writer.finish(
        {
            "kind": "fishy",
            "source": "railsem19",
            "seed": int(seed),
            "out": out,
            "voc": voc is not None,
            "range": [start, end],
        }
    )


def write_fishy_frames(
    frames: Iterable[tuple[str, np.ndarray, np.ndarray]],
    out_dir: str | Path,
    *,
    bank,
    seed: int,
    variants: int = 1,
    crop_scale: tuple[float, float] = (1.0, 1.0),
    out: int = 224,
    min_obstacle_px: int = 100,
    min_rail_fraction: float = 0.01,
    attempts: int = 6,
    config: PasteConfig | None = None,
    far_bias: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
) -> FishyStats:
    """FishyRails from your own frames and rail masks (no polylines needed), folder format.

    Each frame's main track is found in its mask (`core.data.crops.main_track_profile`); the
    seed-§1.3 crops along it (`crop_boxes_from_mask`) each get `variants` pastes, every one with
    its own zoom (log-uniform in `crop_scale`), foot point and obstacle, at crop scale with the
    frame geometry as `write_fishy` does. Written as ``fNAME_KK_V`` (obstacle) and ``cNAME_KK_V``
    (the same window of the untouched frame); ``index.json`` and ``stats.json`` beside them.

    Frame i draws from a generator seeded (seed, i): the same frames give the same set.

    Args:
        frames: (name, image (H, W, 3) uint8, rail mask (H, W) {0, 1}) triples.
        out_dir: output folder.
        bank: the `ObstacleBank` pasted from.
        seed: the one seed.
        variants: pastes per crop box.
        crop_scale: (low, high) zoom of the seed's crop side per paste; (1, 1) is the seed's rule.
        out: crop side, px.
        min_obstacle_px: a positive needs at least this many in-rail obstacle pixels ...
        min_rail_fraction: ... and at least this fraction of the crop's rail pixels.
        attempts: pasting tries per paste.
        config: PasteConfig.
        far_bias: p of a foot-point draw proportional to d^-p, d the rail distance there. The
            mask gives one foot point per image row, so 0 (every row alike) puts obstacles
            nearer the camera than `write_fishy` does on the world's rail polylines, whose points
            crowd together far away. The draw is made within each crop box; on the stand-in
            line, 2 brings the spread of d close to those sets' (docs/BENCHMARKS.md, sixteenth
            session).
        progress: called with (frames done, frames total) when `frames` has a length.

    Returns:
        FishyStats (``frames``: frames read; frames whose mask shows no track give no crop).
    """
    from core.data.crops import crop_boxes_from_mask, main_track_profile

    if variants < 1:
        raise ValueError(f"variants must be >= 1, got {variants}")
    if not 0.0 <= far_bias <= 4.0:
        raise ValueError(f"far_bias must be in [0, 4], got {far_bias}")
    job = _FishyJob(
        seed,
        (0, 0),
        out,
        1,
        attempts,
        min_obstacle_px,
        min_rail_fraction,
        config,
        crop_scale=tuple(crop_scale),
    )
    writer = _FishyWriter(Path(out_dir), min_obstacle_px, min_rail_fraction)
    total = len(frames) if hasattr(frames, "__len__") else 0
    n_frames = 0
    for i, (name, image, rail_mask) in enumerate(frames):
        n_frames += 1
        rng = np.random.default_rng([seed, i])
        height, width = rail_mask.shape
        profile = main_track_profile(rail_mask)
        points = np.stack([profile.centres, profile.rows.astype(np.float64)], axis=1)
        for k, seed_box in enumerate(crop_boxes_from_mask(rail_mask)):
            for v in range(variants):
                box = seed_box
                if job.crop_scale != (1.0, 1.0):
                    low, high = np.log(job.crop_scale)
                    factor = float(np.exp(rng.uniform(low, high)))
                    zoomed = scaled_box(box, factor, (width, height))
                    if zoomed is not None:
                        box = zoomed
                if not len(_foot_candidates(box, points, profile.widths)):
                    continue
                clean = cut_crop(image, box, out)
                crop_mask = (cut_crop(rail_mask, box, out, nearest=True) > 0).astype(np.uint8)
                paste = _CropPaste(box, points, profile.widths, (width, height), job, far_bias)
                hit, rejected = paste.into(clean, crop_mask, bank, rng)
                writer.stats.rejected += rejected
                if hit is None:
                    continue
                pasted, inside, record = hit
                where = {"frame": name, "crop": k, "variant": v, "crop_box": list(box.box)}
                writer.write_pair(
                    f"{name}_{k:02d}_{v}",
                    pasted.image,
                    clean,
                    crop_mask,
                    pasted.label,
                    inside,
                    where | record,
                )
        if progress is not None and total:
            progress(n_frames, total)
    writer.stats.frames = n_frames
    return writer.finish(
        {
            "kind": "fishy",
            "source": "frames",
            "seed": int(seed),
            "out": out,
            "variants": variants,
            "crop_scale": list(crop_scale),
            "far_bias": float(far_bias),
        }
    )


# -- demo frames ------------------------------------------------------------------------------


@dataclass(frozen=True)
class DemoFrame:
    """A full world frame for the app.

    Attributes:
        image: (H, W, 3) uint8 (with the obstacle when asked).
        rail_mask: (H, W) uint8 {0, 1}, obstacle-free.
        label: (H, W) uint8 0/1/2.
        obstacle_box: (left, top, right, bottom) exclusive of all label-2 pixels, or None.
        record: scene record, rail pairs and the pasted obstacles (JSON-ready).
    """

    image: np.ndarray
    rail_mask: np.ndarray
    label: np.ndarray
    obstacle_box: tuple[int, int, int, int] | None
    record: dict[str, Any]


def make_demo_frame(
    seed: int, *, width: int = 1920, height: int = 1080, with_obstacle: bool = True
) -> DemoFrame:
    """Render one world frame and paste one obstacle on its main track (full-frame pasting).

    The scene, the obstacle and every pasting choice follow from `seed`. If the main track offers
    no place for an obstacle (rare), the frame is returned without one.
    """
    from core.world.obstacles import ObstacleBank, sample_procedural

    sample_scene, render, rail_pairs = world_renderer()
    rng = np.random.default_rng(seed)
    spec = sample_scene(int(seed), width=width, height=height)
    rendered = render(spec)
    pairs = rail_pairs(spec)
    rail_mask = rendered.rail_mask.astype(np.uint8)
    record: dict[str, Any] = {"scene": spec.to_json(), "pairs": _pairs_json(pairs), "obstacles": []}
    image, label, box = rendered.image, rail_mask.copy(), None
    if with_obstacle:
        # One drawing is enough for one frame (a bank of every category would take seconds).
        bank = ObstacleBank([sample_procedural(rng)])
        fishy = fishy_frame(image, rail_mask, pairs, bank, rng)
        if fishy is not None:
            image, label = fishy.image, fishy.label
            box = bbox(label == OBSTACLE_LABEL)
            record["obstacles"] = _obstacle_records(fishy)
    return DemoFrame(image, rail_mask, label, box, record)
