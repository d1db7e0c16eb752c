"""Obstacle cut-outs (RGBA + physical width) for FishyRails-style pasting.

Sources:
    * procedural: people, animals, objects and vehicles drawn with numpy/cv2 as shaded solids
      (distance-transform "inflation" gives each part a rounded normal map lit from above, plus
      texture noise, gloss, ambient occlusion at the ground, anti-aliased edges), not flat shapes;
    * bundled: cut-outs with clean masks from the images shipped with scikit-image / matplotlib;
    * a folder of RGBA PNGs (``from_rgba_folder``), or PascalVOC 2012 instances (``from_voc``).

Sampling follows the seed (§1.4): a group is drawn with P(humans) = P(animals) = 1/3 and
P(objects) = P(vehicles) = 1/6 (among the groups present), then a category uniformly within the
group, then a cut-out of that category.

Physical width: `Obstacle.width_m` is the width of the cut-out's alpha bounding box in metres. For
procedural cut-outs it is measured from the drawing (a standing person ~0.5 m, a car side-on
~4.5 m);
VOC and folder cut-outs use the seed's per-class table (person 1 m, car 2 m, ...), which describes
VOC's mix of poses and views rather than one pose.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GROUPS = ("humans", "animals", "objects", "vehicles")
# Seed: a group is drawn from the 6-slot list humans, humans, animals, animals, objects, vehicles.
GROUP_WEIGHTS = {"humans": 2.0, "animals": 2.0, "objects": 1.0, "vehicles": 1.0}

# Seed §1.4 physical widths (m) and groups for the PascalVOC classes it uses.
VOC_WIDTH_M = {
    "bicycle": 2.0,
    "bus": 5.0,
    "car": 2.0,
    "cat": 0.5,
    "chair": 1.0,
    "cow": 2.0,
    "diningtable": 1.5,
    "dog": 1.0,
    "horse": 2.0,
    "motorbike": 1.5,
    "person": 1.0,
    "sheep": 1.5,
    "sofa": 2.0,
    "train": 5.0,
    "tvmonitor": 1.0,
}
VOC_GROUP = {
    "person": "humans",
    **{c: "animals" for c in ("cat", "cow", "dog", "horse", "sheep")},
    **{c: "objects" for c in ("chair", "diningtable", "sofa", "tvmonitor")},
    **{c: "vehicles" for c in ("bicycle", "bus", "car", "motorbike", "train")},
}


@dataclass(frozen=True)
class Obstacle:
    """One cut-out.

    Attributes:
        rgba: (h, w, 4) uint8; alpha 0 outside the object, soft at the edges.
        width_m: physical width of the alpha bounding box, metres.
        category: e.g. "person", "cow", "barrel".
        group: one of GROUPS.
        source: where it came from ("procedural", "bundled:horse", "voc:2007_000032#1", a path).
    """

    rgba: np.ndarray
    width_m: float
    category: str
    group: str
    source: str

    def __post_init__(self) -> None:
        rgba = np.asarray(self.rgba)
        if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.dtype != np.uint8:
            raise ValueError(
                f"obstacle rgba must be (h, w, 4) uint8, got {rgba.shape} {rgba.dtype}"
            )
        if not rgba[..., 3].any():
            raise ValueError(f"obstacle {self.source!r} is fully transparent")
        if not self.width_m > 0:
            raise ValueError(f"obstacle width must be > 0 m, got {self.width_m}")
        if self.group not in GROUPS:
            raise ValueError(f"obstacle group must be one of {GROUPS}, got {self.group!r}")


class ObstacleBank:
    """A collection of obstacles sampled group -> category -> cut-out (seed §1.4)."""

    def __init__(self, obstacles: Iterable[Obstacle]) -> None:
        self._by_group: dict[str, dict[str, list[Obstacle]]] = {}
        self._all: list[Obstacle] = []
        for obstacle in obstacles:
            self._by_group.setdefault(obstacle.group, {}).setdefault(obstacle.category, [])
            self._by_group[obstacle.group][obstacle.category].append(obstacle)
            self._all.append(obstacle)
        if not self._all:
            raise ValueError("an obstacle bank needs at least one obstacle")

    def __len__(self) -> int:
        return len(self._all)

    def __iter__(self):
        return iter(self._all)

    def __add__(self, other: ObstacleBank) -> ObstacleBank:
        return ObstacleBank([*self._all, *other._all])

    @property
    def groups(self) -> tuple[str, ...]:
        return tuple(g for g in GROUPS if g in self._by_group)

    def categories(self, group: str | None = None) -> list[str]:
        groups = [group] if group else self.groups
        return sorted(c for g in groups for c in self._by_group.get(g, {}))

    def sample(self, rng: np.random.Generator) -> Obstacle:
        """Draw a group (weights 2:2:1:1 over the groups present), a category, then a cut-out."""
        groups = self.groups
        weights = np.array([GROUP_WEIGHTS[g] for g in groups], dtype=np.float64)
        group = groups[int(rng.choice(len(groups), p=weights / weights.sum()))]
        categories = sorted(self._by_group[group])
        items = self._by_group[group][categories[int(rng.integers(len(categories)))]]
        return items[int(rng.integers(len(items)))]

    @classmethod
    def procedural(
        cls, seed: int, n: int | None = None, *, px_per_m: float = 150.0
    ) -> ObstacleBank:
        """Draw `n` procedural cut-outs (default: 3 of every category), deterministic in `seed`.

        Categories are visited round-robin, so every category is present once n ≥ their number.
        """
        rng = np.random.default_rng(seed)
        names = sorted(PROCEDURAL)
        n = 3 * len(names) if n is None else int(n)
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        return cls(draw_obstacle(names[i % len(names)], rng, px_per_m=px_per_m) for i in range(n))

    @classmethod
    def bundled(cls) -> ObstacleBank:
        """Cut-outs with clean masks from images shipped with scikit-image and matplotlib."""
        return cls(_bundled_obstacles(np.random.default_rng(0)))

    @classmethod
    def default(cls, seed: int, *, px_per_m: float = 150.0) -> ObstacleBank:
        """Procedural plus bundled cut-outs: the bank behind ``python -m core data fishy``."""
        return cls.procedural(seed, px_per_m=px_per_m) + cls.bundled()

    @classmethod
    def from_rgba_folder(cls, path: str | Path, default_width_m: float = 1.0) -> ObstacleBank:
        """RGBA PNGs from a folder; width/category/group from an optional sidecar NAME.json.

        The sidecar may hold ``{"width_m": 0.8, "category": "dog", "group": "animals"}``; missing
        keys default to `default_width_m`, the file stem's VOC-class prefix or "object", and the
        group of that category (VOC table) or "objects".

        Raises:
            ImageError: the folder is missing or holds no PNG.
            ValueError: a sidecar is not valid JSON or has bad values.
        """
        from core.io.images import ImageError, list_images, read_rgba

        files = [p for p in list_images(path) if p.suffix.lower() == ".png"]
        if not files:
            raise ImageError(f"{path}: no .png cut-outs found")
        obstacles = []
        for file in files:
            meta: dict = {}
            sidecar = file.with_suffix(".json")
            if sidecar.exists():
                try:
                    meta = json.loads(sidecar.read_text(encoding="utf-8"))
                except json.JSONDecodeError as err:
                    raise ValueError(f"{sidecar}: not valid JSON ({err})") from err
                if not isinstance(meta, dict):
                    raise ValueError(f"{sidecar}: expected a JSON object")
            stem_class = file.stem.split("_")[0].lower()
            category = str(
                meta.get("category", stem_class if stem_class in VOC_GROUP else "object")
            )
            group = str(meta.get("group", VOC_GROUP.get(category, "objects")))
            width = float(meta.get("width_m", VOC_WIDTH_M.get(category, default_width_m)))
            rgba = read_rgba(file)
            if not rgba[..., 3].any():
                raise ImageError(f"{file}: alpha channel is empty (fully transparent)")
            obstacles.append(Obstacle(_trim(rgba), width, category, group, str(file)))
        return cls(obstacles)

    @classmethod
    def from_voc(cls, root: str | Path, *, max_objects: int | None = None) -> ObstacleBank:
        """PascalVOC 2012 instances (seed class list and rejection rules; see core.data.voc)."""
        from core.data.voc import iter_voc_objects

        obstacles = []
        for obj in iter_voc_objects(root):
            obstacles.append(
                Obstacle(
                    obj.rgba,
                    VOC_WIDTH_M[obj.category],
                    obj.category,
                    VOC_GROUP[obj.category],
                    f"voc:{obj.image_id}#{obj.instance_id}",
                )
            )
            if max_objects is not None and len(obstacles) >= max_objects:
                break
        if not obstacles:
            raise ValueError(f"{root}: no usable PascalVOC objects found")
        return cls(obstacles)


def _trim(rgba: np.ndarray, margin: int = 4) -> np.ndarray:
    ys, xs = np.nonzero(rgba[..., 3] > 0)
    t, b = max(ys.min() - margin, 0), min(ys.max() + 1 + margin, rgba.shape[0])
    lft, r = max(xs.min() - margin, 0), min(xs.max() + 1 + margin, rgba.shape[1])
    return np.ascontiguousarray(rgba[t:b, lft:r])


# ---------------------------------------------------------------------------------------------
# Drawing: a painter's canvas in metres with shaded parts.

SUPERSAMPLE = 2  # drawn at 2x then area-reduced: anti-aliased, slightly soft edges
LIGHT = np.array([-0.45, -0.65, 0.62])  # (x right, y down, z out of the image): light from top-left
LIGHT = LIGHT / np.linalg.norm(LIGHT)


def _fractal_noise(rng: np.random.Generator, h: int, w: int, cell_px: float) -> np.ndarray:
    """(h, w) float32 zero-mean noise, std 1, features of about `cell_px` plus finer octaves."""
    import cv2

    total = np.zeros((h, w), np.float32)
    amp = 1.0
    for octave in range(3):
        cell = max(cell_px / 2**octave, 1.0)
        gh, gw = int(h / cell) + 2, int(w / cell) + 2
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        total += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        amp *= 0.5
    return total / max(float(total.std()), 1e-6)


class _Sketch:
    """Canvas in metres (x right from 0, y up from the ground at 0); parts are painted in order."""

    def __init__(
        self, width_m: float, height_m: float, px_per_m: float, rng: np.random.Generator
    ) -> None:
        self.rng = rng
        # Keep canvases bounded: big objects (cars, trees) are drawn at a lower density.
        px_per_m = min(px_per_m, 700.0 / max(width_m, height_m))
        self.ppm = px_per_m * SUPERSAMPLE
        self.pad = 6 * SUPERSAMPLE
        self.w = int(math.ceil(width_m * self.ppm)) + 2 * self.pad
        self.h = int(math.ceil(height_m * self.ppm)) + 2 * self.pad
        self.rgb = np.zeros((self.h, self.w, 3), np.float32)
        self.alpha = np.zeros((self.h, self.w), np.float32)
        self.fine = _fractal_noise(rng, self.h, self.w, 0.02 * self.ppm)
        self.coarse = _fractal_noise(rng, self.h, self.w, 0.15 * self.ppm)

    # -- geometry -------------------------------------------------------------------------
    def _pts(self, points: Sequence[Sequence[float]]) -> np.ndarray:
        arr = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        u = self.pad + arr[:, 0] * self.ppm
        v = self.h - self.pad - arr[:, 1] * self.ppm
        return np.round(np.stack([u, v], axis=1) * 16).astype(np.int32)  # 4 bits sub-pixel

    def _blank(self) -> np.ndarray:
        return np.zeros((self.h, self.w), np.uint8)

    def poly(self, points: Sequence[Sequence[float]]) -> np.ndarray:
        import cv2

        mask = self._blank()
        cv2.fillPoly(mask, [self._pts(points)], 255, lineType=cv2.LINE_AA, shift=4)
        return mask

    def ellipse(
        self, centre: Sequence[float], axes: Sequence[float], angle_deg: float = 0.0
    ) -> np.ndarray:
        import cv2

        mask = self._blank()
        c = self._pts([centre])[0]
        ax = (max(1, round(axes[0] * self.ppm * 16)), max(1, round(axes[1] * self.ppm * 16)))
        cv2.ellipse(mask, (int(c[0]), int(c[1])), ax, -angle_deg, 0, 360, 255, -1, cv2.LINE_AA, 4)
        return mask

    def limb(self, points: Sequence[Sequence[float]], thickness_m: float) -> np.ndarray:
        import cv2

        mask = self._blank()
        pts = self._pts(points)
        t = max(1, round(thickness_m * self.ppm))
        cv2.polylines(mask, [pts], False, 255, t, cv2.LINE_AA, shift=4)
        for p in pts:  # round joints and caps
            cv2.circle(mask, (int(p[0]), int(p[1])), max(1, t * 8), 255, -1, cv2.LINE_AA, 4)
        return mask

    def ring(self, centre: Sequence[float], outer_m: float, inner_m: float) -> np.ndarray:
        outer = self.ellipse(centre, (outer_m, outer_m)).astype(np.int16)
        inner = self.ellipse(centre, (inner_m, inner_m)).astype(np.int16)
        return np.clip(outer - inner, 0, 255).astype(np.uint8)

    def rows_above(self, y_m: float) -> np.ndarray:
        """(h, w) uint8 255 for canvas rows above height y_m."""
        mask = self._blank()
        v = int(round(self.h - self.pad - y_m * self.ppm))
        mask[: max(0, v)] = 255
        return mask

    def roughen(self, mask: np.ndarray, amount_m: float) -> np.ndarray:
        """Fray a mask's edge with noise (wool, foliage, rock)."""
        import cv2

        blur = cv2.GaussianBlur(
            mask.astype(np.float32) / 255.0, (0, 0), max(amount_m * self.ppm, 1)
        )
        frayed = blur + 0.35 * self.fine * np.clip(blur * (1 - blur) * 4, 0, 1)
        return (np.clip((frayed - 0.5) * 6 + 0.5, 0, 1) * 255).astype(np.uint8)

    # -- paint ----------------------------------------------------------------------------
    def paint(
        self,
        mask: np.ndarray,
        colour: Sequence[float],
        *,
        roundness: float = 1.0,
        texture: float = 0.04,
        coarse: float = 0.0,
        gloss: float = 0.0,
        shade: float = 1.0,
        colour_map: np.ndarray | None = None,
    ) -> None:
        """Paint a part: base colour x rounded-normal lighting x noise texture (+ gloss).

        Args:
            mask: (h, w) uint8 coverage 0..255 (anti-aliased).
            colour: RGB 0..255.
            roundness: fraction of the part's half-thickness that is curved (0 = flat face).
            texture: amplitude of fine multiplicative noise.
            coarse: amplitude of coarse multiplicative noise.
            gloss: strength of a white specular highlight.
            shade: extra multiplier (far-side limbs are darker).
            colour_map: optional (h, w, 3) per-pixel base colour replacing `colour` (patterns).
        """
        import cv2

        cover = mask.astype(np.float32) / 255.0
        ys, xs = np.nonzero(cover > 0)
        if len(xs) == 0:
            return
        y0, y1 = max(ys.min() - 2, 0), min(ys.max() + 3, self.h)
        x0, x1 = max(xs.min() - 2, 0), min(xs.max() + 3, self.w)
        sub = cover[y0:y1, x0:x1]
        binary = (sub > 0.5).astype(np.uint8)
        dist = cv2.distanceTransform(binary, cv2.DIST_L2, 3)
        radius = max(float(dist.max()) * max(roundness, 1e-3), 1.0)
        t = np.clip(dist / radius, 0.0, 1.0)
        height = np.sqrt(np.clip(1.0 - (1.0 - t) ** 2, 0.0, 1.0)) * radius
        height = cv2.GaussianBlur(height, (0, 0), 1.0)
        gx = cv2.Sobel(height, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(height, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        norm = np.sqrt(gx**2 + gy**2 + 1.0)
        lambert = np.clip((-gx * LIGHT[0] - gy * LIGHT[1] + LIGHT[2]) / norm, 0.0, 1.0)
        light = (0.38 + 0.72 * lambert) * shade
        tex = 1.0 + texture * self.fine[y0:y1, x0:x1] + coarse * self.coarse[y0:y1, x0:x1]
        if colour_map is not None:
            base = colour_map[y0:y1, x0:x1].astype(np.float32)
        else:
            base = np.broadcast_to(np.asarray(colour, np.float32), (*sub.shape, 3))
        rgb = base * (light * tex)[..., None]
        if gloss > 0:
            rgb = rgb + gloss * 255.0 * (lambert**18)[..., None]
        a = sub[..., None]
        self.rgb[y0:y1, x0:x1] = self.rgb[y0:y1, x0:x1] * (1 - a) + rgb * a
        self.alpha[y0:y1, x0:x1] = sub + self.alpha[y0:y1, x0:x1] * (1 - sub)

    def finish(self, *, flip: bool | None = None) -> tuple[np.ndarray, float]:
        """Ambient occlusion + sky gradient, area-reduce, trim. Returns (rgba uint8, width_m)."""
        import cv2

        rows = np.linspace(0.0, 1.0, self.h, dtype=np.float32)[:, None]
        ys = np.nonzero(self.alpha.max(axis=1) > 0.5)[0]
        top, bottom = (ys.min(), ys.max()) if len(ys) else (0, self.h - 1)
        rel = np.clip((rows * (self.h - 1) - top) / max(bottom - top, 1), 0, 1)
        # Sky light from above; the ground occludes the lowest ~15 % a little.
        light = 1.08 - 0.16 * rel - 0.22 * np.clip((rel - 0.85) / 0.15, 0, 1) ** 2
        rgb = np.clip(self.rgb * light[..., None], 0, 255)
        small = (self.w // SUPERSAMPLE, self.h // SUPERSAMPLE)
        premult = cv2.resize(rgb * self.alpha[..., None], small, interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(self.alpha, small, interpolation=cv2.INTER_AREA)
        colour = premult / np.maximum(alpha, 1e-4)[..., None]
        rgba = np.dstack([np.clip(colour, 0, 255), np.clip(alpha * 255, 0, 255)])
        rgba = np.rint(rgba).astype(np.uint8)
        rgba[rgba[..., 3] < 3] = 0
        if flip if flip is not None else bool(self.rng.random() < 0.5):
            rgba = rgba[:, ::-1]
        rgba = _trim(np.ascontiguousarray(rgba))
        xs = np.nonzero(rgba[..., 3].max(axis=0) > 0)[0]
        width_m = (xs.max() - xs.min() + 1) * SUPERSAMPLE / self.ppm
        return rgba, float(width_m)


def _jitter(rng: np.random.Generator, colour: Sequence[float], amount: float = 0.12) -> np.ndarray:
    c = np.asarray(colour, np.float64)
    return np.clip(c * rng.uniform(1 - amount, 1 + amount) + rng.normal(0, 6, 3), 0, 255)


def _pick(rng: np.random.Generator, palette: Sequence[Sequence[float]]) -> np.ndarray:
    return _jitter(rng, palette[int(rng.integers(len(palette)))])


SKIN = [(233, 190, 160), (210, 160, 120), (170, 115, 80), (120, 80, 55), (90, 60, 45)]
HAIR = [(30, 25, 20), (70, 45, 30), (120, 85, 50), (200, 170, 110), (150, 150, 150), (90, 30, 20)]
TOPS = [
    (200, 40, 40),
    (40, 60, 140),
    (30, 30, 35),
    (230, 230, 225),
    (60, 110, 60),
    (130, 130, 135),
    (240, 200, 40),
    (110, 70, 40),
    (150, 40, 110),
    (60, 140, 190),
    (250, 120, 20),
    (210, 235, 40),
]
BOTTOMS = [(45, 60, 100), (30, 30, 35), (90, 90, 95), (120, 100, 70), (60, 70, 50), (150, 140, 120)]
HIVIS = [(250, 120, 20), (215, 240, 40)]
PAINT = [
    (180, 20, 20),
    (20, 40, 120),
    (220, 220, 225),
    (25, 25, 28),
    (150, 155, 160),
    (40, 90, 50),
    (200, 160, 30),
    (90, 20, 30),
    (100, 130, 170),
]


# -- humans -----------------------------------------------------------------------------------


def _head(s: _Sketch, cx: float, neck_y: float, r: float, skin, hair, hat) -> None:
    s.paint(s.limb([(cx, neck_y - 0.02), (cx, neck_y + 0.3 * r)], 0.9 * r), skin * 0.92)
    s.paint(s.ellipse((cx, neck_y + r), (0.8 * r, r)), skin, roundness=1.0, texture=0.03)
    if hat is not None:
        cap = s.ellipse((cx, neck_y + 1.35 * r), (0.95 * r, 0.75 * r))
        cap = np.minimum(cap, s.rows_above(neck_y + 1.25 * r))
        s.paint(cap, hat, gloss=0.25, texture=0.02)
    else:
        top = s.ellipse((cx, neck_y + 1.15 * r), (0.86 * r, 0.9 * r))
        s.paint(np.minimum(top, s.rows_above(neck_y + 1.2 * r)), hair, texture=0.25)


def _person(rng: np.random.Generator, ppm: float, pose: str) -> tuple[np.ndarray, float]:
    tall = rng.uniform(1.55, 1.95) if pose != "child" else rng.uniform(1.0, 1.35)
    skin, hair = _pick(rng, SKIN), _pick(rng, HAIR)
    worker = rng.random() < 0.25
    top = _pick(rng, HIVIS if worker else TOPS)
    bottom = _pick(rng, BOTTOMS)
    shoes = _jitter(rng, (35, 30, 28))
    hat = _pick(rng, [(240, 240, 235), (245, 200, 30), (250, 120, 20)]) if worker else None
    if hat is None and rng.random() < 0.2:
        hat = _pick(rng, TOPS)
    s = _Sketch(1.4 if pose != "sitting" else 1.2, tall + 0.05, ppm, rng)
    cx, h = 0.7 if pose != "sitting" else 0.45, tall
    r = 0.065 * h
    reflect = (200, 205, 200)
    if pose in ("standing", "child"):
        hip, knee, ankle, shoulder = 0.52 * h, 0.28 * h, 0.045 * h, 0.81 * h
        sway = rng.uniform(-0.02, 0.02) * h
        for side in (-1, 1):
            leg = [
                (cx + side * 0.05 * h, hip),
                (cx + side * 0.055 * h + sway, knee),
                (cx + side * 0.06 * h + sway, ankle),
            ]
            s.paint(s.limb(leg, 0.078 * h), bottom, texture=0.08, roundness=0.9)
            s.paint(
                s.ellipse((cx + side * 0.065 * h + sway, 0.022 * h), (0.04 * h, 0.024 * h)),
                shoes,
                gloss=0.1,
            )
        torso = s.poly(
            [
                (cx - 0.12 * h, shoulder),
                (cx + 0.12 * h, shoulder),
                (cx + 0.095 * h, hip - 0.02 * h),
                (cx - 0.095 * h, hip - 0.02 * h),
            ]
        )
        torso = np.maximum(torso, s.ellipse((cx, shoulder - 0.02 * h), (0.125 * h, 0.04 * h)))
        s.paint(torso, top, texture=0.07, coarse=0.05, roundness=0.7)
        if worker:
            band = np.minimum(torso, s.rows_above(0.66 * h)) - np.minimum(
                torso, s.rows_above(0.63 * h)
            )
            s.paint(band, reflect, roundness=0.7, gloss=0.3)
        raise_ = rng.uniform(0, 0.1) * h
        for side in (-1, 1):
            arm = [
                (cx + side * 0.11 * h, shoulder - 0.02 * h),
                (cx + side * 0.145 * h, 0.64 * h + raise_ * 0.3),
                (cx + side * 0.15 * h, 0.46 * h + raise_),
            ]
            s.paint(s.limb(arm, 0.055 * h), top * 0.95, texture=0.07, roundness=0.9)
            s.paint(s.ellipse(arm[-1], (0.024 * h, 0.03 * h)), skin)
        _head(s, cx, shoulder + 0.01 * h, r, skin, hair, hat)
    elif pose in ("walking", "walking_flat"):
        hip, shoulder = 0.52 * h, 0.81 * h
        stride = rng.uniform(0.12, 0.2) * h
        back_leg = [(cx, hip), (cx - 0.5 * stride, 0.27 * h), (cx - stride, 0.05 * h)]
        front_leg = [(cx, hip), (cx + 0.55 * stride, 0.28 * h), (cx + 0.8 * stride, 0.045 * h)]
        s.paint(s.limb(back_leg, 0.075 * h), bottom, texture=0.08, shade=0.8)
        s.paint(
            s.ellipse((back_leg[-1][0] - 0.01 * h, 0.025 * h), (0.06 * h, 0.022 * h), 15),
            shoes,
            shade=0.8,
        )
        back_arm = [(cx, shoulder - 0.03 * h), (cx + 0.06 * h, 0.64 * h), (cx + 0.12 * h, 0.5 * h)]
        s.paint(s.limb(back_arm, 0.05 * h), top, shade=0.8)
        s.paint(s.ellipse(back_arm[-1], (0.022 * h, 0.028 * h)), skin, shade=0.8)
        s.paint(s.limb(front_leg, 0.078 * h), bottom, texture=0.08)
        s.paint(
            s.ellipse((front_leg[-1][0] + 0.03 * h, 0.022 * h), (0.06 * h, 0.022 * h)),
            shoes,
            gloss=0.1,
        )
        torso = s.poly(
            [
                (cx - 0.06 * h, shoulder),
                (cx + 0.065 * h, shoulder),
                (cx + 0.06 * h, hip - 0.02 * h),
                (cx - 0.055 * h, hip - 0.02 * h),
            ]
        )
        torso = np.maximum(torso, s.ellipse((cx, shoulder - 0.01 * h), (0.065 * h, 0.04 * h)))
        s.paint(torso, top, texture=0.07, coarse=0.05, roundness=0.8)
        front_arm = [(cx, shoulder - 0.03 * h), (cx - 0.07 * h, 0.65 * h), (cx - 0.1 * h, 0.5 * h)]
        s.paint(s.limb(front_arm, 0.055 * h), top * 0.96, texture=0.07)
        s.paint(s.ellipse(front_arm[-1], (0.022 * h, 0.028 * h)), skin)
        _head(s, cx + 0.01 * h, shoulder + 0.01 * h, r, skin, hair, hat)
    elif pose == "sitting":
        hip = 0.07 * h
        shoulder = hip + 0.33 * h
        knee = (cx + 0.25 * h, 0.2 * h)
        foot = (cx + 0.3 * h, 0.03 * h)
        s.paint(s.limb([(cx, hip), knee, foot], 0.08 * h), bottom, texture=0.08, shade=0.85)
        s.paint(s.ellipse((foot[0] + 0.03 * h, 0.022 * h), (0.055 * h, 0.022 * h)), shoes)
        s.paint(
            s.limb([(cx + 0.02 * h, hip), (knee[0] - 0.02 * h, knee[1] + 0.01 * h)], 0.085 * h),
            bottom,
            texture=0.08,
        )
        torso = s.poly(
            [
                (cx - 0.07 * h, shoulder),
                (cx + 0.06 * h, shoulder),
                (cx + 0.08 * h, hip),
                (cx - 0.08 * h, hip),
            ]
        )
        torso = np.maximum(torso, s.ellipse((cx, shoulder - 0.01 * h), (0.07 * h, 0.04 * h)))
        s.paint(torso, top, texture=0.07, coarse=0.05, roundness=0.8)
        arm = [
            (cx, shoulder - 0.03 * h),
            (cx + 0.08 * h, hip + 0.17 * h),
            (knee[0] - 0.01 * h, knee[1] + 0.03 * h),
        ]
        s.paint(s.limb(arm, 0.055 * h), top * 0.96, texture=0.07)
        s.paint(s.ellipse(arm[-1], (0.024 * h, 0.028 * h)), skin)
        _head(s, cx + 0.015 * h, shoulder + 0.01 * h, r, skin, hair, hat)
    else:  # lying: a standing person seen from the side, rotated onto the ground
        rgba, _ = _person(rng, ppm, "walking_flat")
        rgba = np.ascontiguousarray(np.rot90(rgba, k=1 if rng.random() < 0.5 else -1))
        xs = np.nonzero(rgba[..., 3].max(axis=0) > 0)[0]
        return rgba, float(xs.max() - xs.min() + 1) / ppm
    if pose == "walking_flat":
        return s.finish(flip=False)
    return s.finish()


# -- animals ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Quadruped:
    length: tuple[float, float]  # body length range, m
    body_h: float  # body depth / length
    leg: float  # leg length / length
    leg_th: float  # leg thickness / length
    neck: float  # neck length / length
    neck_angle: tuple[float, float]  # degrees above horizontal
    head: float  # head length / length
    coats: tuple[tuple[int, int, int], ...]
    tail: float  # tail length / length
    tail_angle: float  # degrees below horizontal (negative: raised)
    wool: bool = False
    patches: bool = False
    antlers: bool = False
    horns: bool = False
    ears: float = 0.06


ANIMALS = {
    "cow": _Quadruped(
        (1.7, 2.1),
        0.42,
        0.34,
        0.075,
        0.22,
        (5, 25),
        0.27,
        ((35, 30, 30), (120, 75, 45), (200, 170, 130), (90, 50, 30)),
        0.5,
        80,
        patches=True,
        horns=True,
    ),
    "horse": _Quadruped(
        (1.5, 1.75),
        0.38,
        0.55,
        0.055,
        0.45,
        (45, 60),
        0.3,
        ((110, 60, 30), (60, 35, 20), (25, 20, 20), (170, 160, 150), (150, 90, 40)),
        0.55,
        70,
    ),
    "deer": _Quadruped(
        (1.1, 1.35),
        0.36,
        0.6,
        0.04,
        0.4,
        (50, 70),
        0.24,
        ((140, 90, 50), (120, 80, 50), (160, 115, 70)),
        0.12,
        20,
        antlers=True,
    ),
    "sheep": _Quadruped(
        (1.0, 1.25),
        0.48,
        0.33,
        0.06,
        0.18,
        (10, 30),
        0.24,
        ((225, 220, 205), (200, 190, 170), (235, 232, 225)),
        0.15,
        80,
        wool=True,
    ),
    "dog": _Quadruped(
        (0.55, 0.95),
        0.36,
        0.45,
        0.08,
        0.25,
        (35, 55),
        0.3,
        ((40, 30, 25), (180, 130, 70), (230, 220, 200), (120, 80, 50), (90, 90, 95)),
        0.4,
        -30,
        ears=0.1,
    ),
    "cat": _Quadruped(
        (0.4, 0.5),
        0.38,
        0.42,
        0.08,
        0.15,
        (30, 50),
        0.28,
        ((60, 55, 50), (200, 120, 50), (220, 215, 205), (120, 115, 110)),
        0.75,
        -60,
        ears=0.12,
    ),
}


def _animal(rng: np.random.Generator, ppm: float, kind: str) -> tuple[np.ndarray, float]:
    spec = ANIMALS[kind]
    L = rng.uniform(*spec.length)
    bh, leg, leg_th = spec.body_h * L, spec.leg * L, spec.leg_th * L
    coat = _pick(rng, spec.coats)
    dark = coat * 0.55
    s = _Sketch(2.3 * L, leg + bh + spec.neck * L + spec.head * L + 0.3 * L, ppm, rng)
    x0 = 0.45 * L
    belly = leg
    legs = [(x0 + 0.12 * L, 0.85), (x0 + 0.86 * L, 0.85), (x0 + 0.2 * L, 1.0), (x0 + 0.8 * L, 1.0)]
    hoof = (40, 35, 30) if kind in ("cow", "horse", "deer", "sheep") else coat * 0.8
    leg_colour = (50, 45, 40) if spec.wool else coat
    for i, (lx, shade) in enumerate(legs):
        rear = i % 2 == 0
        bend = rng.uniform(-0.06, 0.06) * leg
        joint = (lx + (0.04 * L if rear else -0.01 * L) + bend, 0.5 * leg)
        pts = [(lx, belly + 0.25 * bh), joint, (lx + bend * 0.5, 0.02 * L)]
        s.paint(s.limb(pts, leg_th * (1.3 if rear else 1.0)), leg_colour, shade=shade, texture=0.1)
        s.paint(s.ellipse((pts[-1][0], 0.02 * L), (0.55 * leg_th, 0.025 * L)), hoof, shade=shade)
    # Tail from the rump.
    ta = math.radians(spec.tail_angle)
    tail_end = (
        x0 - spec.tail * L * math.cos(ta) * 0.6,
        belly + 0.85 * bh - spec.tail * L * math.sin(ta),
    )
    s.paint(
        s.limb([(x0 + 0.02 * L, belly + 0.85 * bh), tail_end], 0.025 * L + 0.2 * leg_th),
        coat * 0.9 if not spec.wool else coat,
        texture=0.15,
    )
    body = np.maximum.reduce(
        [
            s.ellipse((x0 + 0.5 * L, belly + 0.5 * bh), (0.5 * L, 0.5 * bh)),
            s.ellipse((x0 + 0.2 * L, belly + 0.55 * bh), (0.2 * L, 0.47 * bh)),
            s.ellipse((x0 + 0.8 * L, belly + 0.55 * bh), (0.2 * L, 0.52 * bh)),
        ]
    )
    if spec.wool:
        body = s.roughen(body, 0.02)
    colour_map = None
    if spec.patches and rng.random() < 0.6:
        patch = s.coarse > rng.uniform(-0.3, 0.5)
        white = _jitter(rng, (235, 232, 225), 0.05)
        colour_map = np.where(patch[..., None], white, _jitter(rng, (30, 28, 28), 0.1))
    s.paint(body, coat, texture=0.25 if spec.wool else 0.08, coarse=0.06, colour_map=colour_map)
    # Neck and head.
    na = math.radians(rng.uniform(*spec.neck_angle))
    base = (x0 + 0.9 * L, belly + 0.6 * bh)
    nl = spec.neck * L
    head_base = (base[0] + nl * math.cos(na), base[1] + nl * math.sin(na))
    neck_th = 0.55 * bh if kind != "cat" else 0.5 * bh
    s.paint(s.limb([base, head_base], neck_th), coat, texture=0.1, colour_map=colour_map)
    hl = spec.head * L
    down = math.radians(-50 if kind in ("horse", "cow", "sheep") else -25)
    snout = (head_base[0] + hl * math.cos(down) * 0.8, head_base[1] + hl * math.sin(down) * 0.8)
    head_colour = (40, 35, 32) if spec.wool and rng.random() < 0.5 else coat
    head_th = 0.42 * hl if kind not in ("cat", "dog") else 0.6 * hl
    s.paint(s.limb([head_base, snout], head_th), head_colour, texture=0.08)
    s.paint(s.ellipse(snout, (0.3 * head_th, 0.28 * head_th)), np.asarray(head_colour) * 0.7)
    ear = spec.ears * L
    s.paint(
        s.poly(
            [
                (head_base[0] - 0.1 * ear, head_base[1] + 0.1 * ear),
                (head_base[0] - 0.4 * ear, head_base[1] + ear),
                (head_base[0] + 0.35 * ear, head_base[1] + 0.25 * ear),
            ]
        ),
        np.asarray(head_colour) * 0.85,
    )
    eye = (head_base[0] + 0.25 * hl * math.cos(down), head_base[1] + 0.1 * hl)
    s.paint(s.ellipse(eye, (0.03 * hl, 0.03 * hl)), (15, 12, 10), gloss=0.5)
    if spec.horns and rng.random() < 0.5:
        s.paint(
            s.limb(
                [
                    (head_base[0], head_base[1] + 0.1 * hl),
                    (head_base[0] - 0.05 * L, head_base[1] + 0.28 * hl),
                ],
                0.02 * L,
            ),
            (220, 210, 180),
        )
    if spec.antlers and rng.random() < 0.5:
        antler = (150, 120, 90)
        bx, by = head_base[0] - 0.05 * hl, head_base[1] + 0.15 * hl
        tips = [(bx - 0.12 * L, by + 0.35 * L), (bx + 0.05 * L, by + 0.4 * L)]
        s.paint(s.limb([(bx, by), (bx - 0.05 * L, by + 0.2 * L), tips[0]], 0.018 * L), antler)
        s.paint(s.limb([(bx - 0.05 * L, by + 0.2 * L), tips[1]], 0.015 * L), antler)
    del dark
    return s.finish()


# -- objects ----------------------------------------------------------------------------------


def _box(rng: np.random.Generator, ppm: float, crate: bool) -> tuple[np.ndarray, float]:
    w, h = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.9)
    depth = rng.uniform(0.3, 0.8)
    dx, dy = 0.35 * depth, 0.3 * depth
    base = _pick(
        rng, [(150, 115, 75), (175, 140, 95)] if crate else [(185, 150, 105), (165, 125, 85)]
    )
    s = _Sketch(w + dx + 0.1, h + dy + 0.1, ppm, rng)
    x0 = 0.05
    front = s.poly([(x0, 0), (x0 + w, 0), (x0 + w, h), (x0, h)])
    side = s.poly([(x0 + w, 0), (x0 + w + dx, dy), (x0 + w + dx, h + dy), (x0 + w, h)])
    top = s.poly([(x0, h), (x0 + w, h), (x0 + w + dx, h + dy), (x0 + dx, h + dy)])
    grain = 0.18 if crate else 0.05
    s.paint(side, base, roundness=0.0, shade=0.7, texture=grain)
    s.paint(top, base, roundness=0.0, shade=1.15, texture=grain)
    s.paint(front, base, roundness=0.0, shade=0.92, texture=grain, coarse=0.05)
    if crate:  # dark gaps between planks
        n = int(rng.integers(3, 6))
        for i in range(1, n):
            y = h * i / n
            s.paint(s.limb([(x0, y), (x0 + w, y)], 0.012), base * 0.35, roundness=0.0)
        s.paint(s.limb([(x0 + 0.02, 0.02), (x0 + w - 0.02, h - 0.02)], 0.05), base * 0.85)
    else:  # packing tape
        tape = _pick(rng, [(200, 170, 120), (230, 225, 210), (180, 140, 90)])
        s.paint(
            s.poly(
                [
                    (x0 + dx * 0.5 + w * 0.45, h + dy * 0.5),
                    (x0 + dx * 0.5 + w * 0.55, h + dy * 0.5),
                    (x0 + w * 0.55, h),
                    (x0 + w * 0.45, h),
                ]
            ),
            tape,
            roundness=0.0,
            gloss=0.2,
        )
        s.paint(
            s.poly(
                [
                    (x0 + w * 0.45, h),
                    (x0 + w * 0.55, h),
                    (x0 + w * 0.55, h - 0.15),
                    (x0 + w * 0.45, h - 0.15),
                ]
            ),
            tape * 0.95,
            roundness=0.0,
            gloss=0.2,
        )
    return s.finish()


def _sofa(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    w, h = rng.uniform(1.5, 2.2), rng.uniform(0.75, 0.95)
    fabric = _pick(
        rng,
        [
            (120, 40, 40),
            (60, 70, 90),
            (150, 140, 120),
            (50, 50, 55),
            (90, 110, 70),
            (170, 160, 150),
            (110, 75, 50),
        ],
    )
    s = _Sketch(w + 0.1, h + 0.1, ppm, rng)
    x0, arm, seat = 0.05, 0.18, 0.45
    for fx in (x0 + 0.1, x0 + w - 0.1):
        s.paint(s.limb([(fx, 0.0), (fx, 0.08)], 0.05), (40, 30, 25))
    s.paint(
        s.poly(
            [
                (x0 + arm * 0.6, seat - 0.05),
                (x0 + w - arm * 0.6, seat - 0.05),
                (x0 + w - arm * 0.6, h),
                (x0 + arm * 0.6, h),
            ]
        ),
        fabric * 0.85,
        roundness=0.25,
        texture=0.06,
    )
    s.paint(
        s.poly(
            [
                (x0 + arm, 0.08),
                (x0 + w - arm, 0.08),
                (x0 + w - arm, seat - 0.1),
                (x0 + arm, seat - 0.1),
            ]
        ),
        fabric * 0.9,
        roundness=0.3,
        texture=0.06,
    )
    n = 2 if w < 1.8 else 3
    cw = (w - 2 * arm) / n
    for i in range(n):
        cx = x0 + arm + cw * i
        s.paint(
            s.poly(
                [
                    (cx + 0.01, seat - 0.12),
                    (cx + cw - 0.01, seat - 0.12),
                    (cx + cw - 0.01, seat + 0.02),
                    (cx + 0.01, seat + 0.02),
                ]
            ),
            fabric,
            roundness=0.6,
            texture=0.06,
        )
        s.paint(
            s.poly(
                [
                    (cx + 0.02, seat + 0.03),
                    (cx + cw - 0.02, seat + 0.03),
                    (cx + cw - 0.03, h - 0.04),
                    (cx + 0.03, h - 0.04),
                ]
            ),
            fabric * 0.95,
            roundness=0.5,
            texture=0.06,
        )
    for ax in (x0, x0 + w - arm):
        s.paint(
            s.poly([(ax, 0.08), (ax + arm, 0.08), (ax + arm, seat + 0.15), (ax, seat + 0.15)]),
            fabric,
            roundness=0.5,
            texture=0.06,
        )
    return s.finish()


def _chair(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    w, seat, h = rng.uniform(0.42, 0.55), rng.uniform(0.42, 0.48), rng.uniform(0.8, 1.0)
    colour = _pick(
        rng, [(120, 80, 45), (160, 115, 70), (30, 30, 32), (200, 200, 195), (60, 90, 140)]
    )
    s = _Sketch(w + 0.15, h + 0.05, ppm, rng)
    x0 = 0.07
    for lx, shade in ((x0 + 0.05, 0.75), (x0 + w - 0.05, 0.75), (x0, 1.0), (x0 + w, 1.0)):
        s.paint(s.limb([(lx, 0.0), (lx, seat)], 0.035), colour, shade=shade, roundness=0.8)
    s.paint(
        s.poly(
            [
                (x0 - 0.02, seat - 0.03),
                (x0 + w + 0.02, seat - 0.03),
                (x0 + w + 0.05, seat + 0.03),
                (x0 + 0.01, seat + 0.03),
            ]
        ),
        colour,
        roundness=0.2,
    )
    for lx in (x0 + 0.02, x0 + w - 0.02):
        s.paint(s.limb([(lx + 0.02, seat), (lx + 0.03, h)], 0.035), colour, roundness=0.8)
    s.paint(
        s.poly(
            [
                (x0 + 0.03, h - 0.2),
                (x0 + w + 0.01, h - 0.2),
                (x0 + w + 0.01, h - 0.02),
                (x0 + 0.03, h - 0.02),
            ]
        ),
        colour * 1.05,
        roundness=0.3,
    )
    return s.finish()


def _rock(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    w = rng.uniform(0.35, 1.4)
    h = w * rng.uniform(0.45, 0.8)
    colour = _pick(
        rng, [(120, 118, 112), (140, 125, 105), (90, 88, 85), (165, 160, 150), (110, 95, 80)]
    )
    s = _Sketch(w + 0.1, h + 0.1, ppm, rng)
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    radius = 1.0 + 0.12 * rng.standard_normal(24)
    xs = 0.05 + w / 2 + (w / 2) * radius * np.cos(angles)
    ys = h / 2 + (h / 2) * radius * np.sin(angles)
    ys = np.maximum(ys, 0.0)  # resting on the ground
    mask = s.roughen(s.poly(np.stack([xs, ys], 1)), 0.005)
    s.paint(mask, colour, roundness=1.0, texture=0.18, coarse=0.15)
    return s.finish()


def _branch(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    length = rng.uniform(1.5, 4.0)
    thick = length * rng.uniform(0.04, 0.08)
    bark = _pick(rng, [(90, 70, 50), (70, 60, 50), (120, 100, 80), (60, 45, 35)])
    leaves = rng.random() < 0.6
    s = _Sketch(length + 0.4, 0.5 * length, ppm, rng)
    x0, tilt = 0.2, rng.uniform(-0.05, 0.12)
    trunk = [
        (x0, thick / 2),
        (x0 + length * 0.5, thick / 2 + tilt * length * 0.5),
        (x0 + length, thick / 2 + tilt * length),
    ]
    twigs = []
    for _ in range(int(rng.integers(3, 7))):
        t = rng.uniform(0.2, 0.95)
        bx, by = x0 + t * length, thick / 2 + tilt * t * length
        ang = math.radians(rng.uniform(20, 80))
        tl = rng.uniform(0.15, 0.4) * length * (1.1 - t)
        end = (bx + tl * math.cos(ang), by + tl * math.sin(ang))
        twigs.append(((bx, by), end, thick * rng.uniform(0.25, 0.5)))
    for start, end, th in twigs:
        s.paint(s.limb([start, end], th), bark, texture=0.25, shade=0.9)
    if leaves:
        green = _pick(rng, [(60, 95, 40), (90, 110, 45), (120, 120, 50), (140, 100, 40)])
        for _, end, _ in twigs:
            blob = s.roughen(s.ellipse(end, (0.12 * length, 0.07 * length)), 0.03)
            s.paint(blob, green, texture=0.35, coarse=0.2, roundness=0.8)
    s.paint(s.limb(trunk, thick), bark, texture=0.3, coarse=0.1)
    return s.finish()


def _trolley(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    metal = _pick(rng, [(175, 178, 182), (140, 145, 150), (200, 60, 50), (50, 90, 160)])
    s = _Sketch(1.1, 1.1, ppm, rng)
    x0, w, bottom, top = 0.05, 0.85, 0.4, 0.95
    wire = 0.012
    basket = [(x0, top), (x0 + w, top), (x0 + w - 0.12, bottom), (x0 + 0.05, bottom)]
    for i in range(9):  # vertical wires
        t = i / 8
        xt = x0 + t * w
        xb = x0 + 0.05 + t * (w - 0.17)
        s.paint(s.limb([(xt, top), (xb, bottom)], wire), metal, gloss=0.4, roundness=1.0)
    for j in range(5):  # horizontal wires
        t = j / 4
        y = bottom + t * (top - bottom)
        xl = x0 + 0.05 - t * 0.05
        xr = x0 + w - 0.12 + t * 0.12
        s.paint(s.limb([(xl, y), (xr, y)], wire), metal, gloss=0.4)
    s.paint(s.limb(basket + [basket[0]], 0.02), metal, gloss=0.5)
    s.paint(s.limb([(x0 - 0.02, top + 0.05), (x0 + 0.02, top - 0.05)], 0.03), (40, 40, 40))
    s.paint(
        s.limb([(x0 + 0.08, 0.08), (x0 + w - 0.1, 0.08), (x0 + w - 0.12, bottom)], 0.025), metal
    )
    s.paint(s.limb([(x0 + 0.08, 0.08), (x0 + 0.05, bottom)], 0.025), metal)
    for wx in (x0 + 0.1, x0 + w - 0.12):
        s.paint(s.ellipse((wx, 0.045), (0.045, 0.045)), (30, 30, 32), gloss=0.2)
    return s.finish()


def _barrel(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    w, h = rng.uniform(0.55, 0.62), rng.uniform(0.85, 0.92)
    paint = _pick(
        rng,
        [
            (30, 70, 140),
            (170, 30, 30),
            (40, 100, 50),
            (30, 30, 32),
            (220, 180, 30),
            (120, 120, 125),
        ],
    )
    s = _Sketch(w + 0.1, h + 0.1, ppm, rng)
    x0 = 0.05
    body = s.poly([(x0, 0.01), (x0 + w, 0.01), (x0 + w, h - 0.01), (x0, h - 0.01)])
    rust = np.clip(s.coarse * 0.5 - 0.4, 0, 1)[..., None]
    colour_map = paint * (1 - rust) + np.array([120, 70, 40]) * rust
    s.paint(body, paint, roundness=1.0, texture=0.05, gloss=0.25, colour_map=colour_map)
    for y in (0.02, h * 0.33, h * 0.66, h - 0.02):
        s.paint(s.limb([(x0, y), (x0 + w, y)], 0.022), paint * 0.8, roundness=1.0, gloss=0.3)
    top = s.ellipse((x0 + w / 2, h), (w / 2, 0.05))
    s.paint(np.minimum(top, s.rows_above(h - 0.01)), paint * 1.1, roundness=0.3)
    return s.finish()


def _suitcase(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    w, h = rng.uniform(0.38, 0.52), rng.uniform(0.55, 0.75)
    shell = _pick(
        rng, [(30, 30, 35), (150, 30, 40), (40, 70, 130), (170, 170, 175), (200, 150, 50)]
    )
    s = _Sketch(w + 0.1, h + 0.25, ppm, rng)
    x0 = 0.05
    for wx in (x0 + 0.06, x0 + w - 0.06):
        s.paint(s.ellipse((wx, 0.03), (0.03, 0.03)), (25, 25, 25))
    s.paint(
        s.limb(
            [(x0 + 0.08, h), (x0 + 0.08, h + 0.17), (x0 + w - 0.08, h + 0.17), (x0 + w - 0.08, h)],
            0.02,
        ),
        (60, 60, 65),
        gloss=0.5,
    )
    body = s.poly([(x0, 0.05), (x0 + w, 0.05), (x0 + w, h + 0.02), (x0, h + 0.02)])
    s.paint(body, shell, roundness=0.35, gloss=0.2, texture=0.04)
    for i in range(1, 4):
        x = x0 + w * i / 4
        s.paint(s.limb([(x, 0.08), (x, h - 0.02)], 0.012), shell * 0.75, roundness=1.0)
    return s.finish()


def _tyre(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    d = rng.uniform(0.55, 1.0)
    s = _Sketch(d + 0.1, d + 0.1, ppm, rng)
    c = (0.05 + d / 2, d / 2)
    rubber = _jitter(rng, (35, 35, 37), 0.2)
    s.paint(s.ring(c, d / 2, d * 0.3), rubber, texture=0.25, roundness=1.0, gloss=0.08)
    if rng.random() < 0.5:  # still on its rim
        s.paint(s.ring(c, d * 0.3, d * 0.12), (150, 150, 155), gloss=0.4)
    return s.finish()


def _bin(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    w, h = rng.uniform(0.55, 0.7), rng.uniform(0.95, 1.1)
    plastic = _pick(rng, [(40, 90, 50), (60, 60, 65), (40, 70, 140), (110, 80, 50), (170, 160, 40)])
    s = _Sketch(w + 0.15, h + 0.1, ppm, rng)
    x0 = 0.07
    s.paint(
        s.poly([(x0 + 0.03, 0.03), (x0 + w - 0.03, 0.03), (x0 + w, h - 0.08), (x0, h - 0.08)]),
        plastic,
        roundness=0.3,
        texture=0.05,
        gloss=0.15,
    )
    s.paint(
        s.poly(
            [(x0 - 0.03, h - 0.1), (x0 + w + 0.03, h - 0.1), (x0 + w + 0.02, h), (x0 - 0.02, h)]
        ),
        plastic * 0.9,
        roundness=0.4,
        gloss=0.2,
    )
    s.paint(s.ellipse((x0 + w - 0.05, 0.06), (0.06, 0.06)), (25, 25, 25))
    return s.finish()


def _cone(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    h = rng.uniform(0.5, 0.8)
    w = 0.42 * h
    s = _Sketch(w + 0.15, h + 0.05, ppm, rng)
    x0 = 0.07
    orange = _jitter(rng, (245, 95, 20), 0.08)
    s.paint(
        s.poly([(x0 - 0.04, 0.0), (x0 + w + 0.04, 0.0), (x0 + w + 0.04, 0.04), (x0 - 0.04, 0.04)]),
        orange * 0.8,
        roundness=0.2,
    )
    cone = s.poly([(x0, 0.04), (x0 + w, 0.04), (x0 + w / 2 + 0.02, h), (x0 + w / 2 - 0.02, h)])
    s.paint(cone, orange, roundness=1.0, gloss=0.2)
    band = np.minimum(cone, s.rows_above(0.62 * h)) - np.minimum(cone, s.rows_above(0.48 * h))
    s.paint(band, (235, 235, 235), roundness=1.0, gloss=0.3)
    return s.finish()


# -- vehicles ---------------------------------------------------------------------------------


def _wheel(s: _Sketch, c: tuple[float, float], r: float) -> None:
    s.paint(s.ellipse(c, (r, r)), (28, 28, 30), texture=0.15, roundness=0.8)
    s.paint(s.ellipse(c, (0.6 * r, 0.6 * r)), (160, 162, 166), gloss=0.5, roundness=0.5)
    s.paint(s.ellipse(c, (0.2 * r, 0.2 * r)), (90, 90, 95))


def _car(rng: np.random.Generator, ppm: float, van: bool) -> tuple[np.ndarray, float]:
    length = rng.uniform(4.8, 5.4) if van else rng.uniform(3.9, 4.8)
    height = rng.uniform(1.9, 2.3) if van else rng.uniform(1.35, 1.55)
    colour = _pick(rng, PAINT)
    s = _Sketch(length + 0.2, height + 0.1, ppm, rng)
    x0, r = 0.1, 0.32
    sill, belt = 0.3, 0.55 * height if not van else 0.5 * height
    if van:
        body = [
            (x0, sill),
            (x0 + length, sill),
            (x0 + length, belt),
            (x0 + length - 0.25, height),
            (x0 + 0.9, height),
            (x0 + 0.15, belt + 0.1),
        ]
        glass = [
            (x0 + 0.25, belt + 0.05),
            (x0 + 0.85, height - 0.12),
            (x0 + 1.6, height - 0.12),
            (x0 + 1.6, belt + 0.05),
        ]
    else:
        body = [
            (x0, sill),
            (x0 + length, sill),
            (x0 + length, belt + 0.05),
            (x0 + 0.75 * length, belt + 0.12),
            (x0 + 0.62 * length, height),
            (x0 + 0.3 * length, height),
            (x0 + 0.2 * length, belt + 0.1),
            (x0, belt),
        ]
        glass = [
            (x0 + 0.23 * length, belt + 0.1),
            (x0 + 0.32 * length, height - 0.05),
            (x0 + 0.6 * length, height - 0.05),
            (x0 + 0.71 * length, belt + 0.12),
        ]
    s.paint(s.poly(body), colour, roundness=0.35, gloss=0.45, texture=0.02)
    # Glass reflects the sky: lighter at the top, darker towards the sill, with a faint streak.
    rows = np.linspace(1.35, 0.7, s.h, dtype=np.float32)[:, None]
    cols = 1.0 + 0.12 * np.sin(np.linspace(0, 3 * np.pi, s.w, dtype=np.float32))[None, :]
    sheen = (rows * cols)[..., None]
    s.paint(
        s.poly(glass),
        (40, 50, 60),
        roundness=0.1,
        gloss=0.3,
        colour_map=np.array([40, 50, 60]) * sheen,
    )
    s.paint(
        s.limb([(x0 + 0.02, sill + 0.05), (x0 + length - 0.02, sill + 0.05)], 0.1),
        colour * 0.4,
        roundness=0.6,
    )
    for fx in (x0 + 0.18 * length, x0 + 0.8 * length):
        s.paint(s.ellipse((fx, r), (r + 0.06, r + 0.06)), (15, 15, 15), roundness=0.2)
        _wheel(s, (fx, r), r)
    s.paint(s.ellipse((x0 + length - 0.05, belt - 0.05), (0.06, 0.05)), (250, 240, 200), gloss=0.5)
    s.paint(s.ellipse((x0 + 0.04, belt - 0.05), (0.05, 0.06)), (200, 30, 30), gloss=0.4)
    return s.finish()


def _car_rear(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    width, height = rng.uniform(1.7, 1.9), rng.uniform(1.35, 1.6)
    colour = _pick(rng, PAINT)
    s = _Sketch(width + 0.2, height + 0.1, ppm, rng)
    x0 = 0.1
    for wx in (x0 + 0.12, x0 + width - 0.12):
        s.paint(
            s.poly([(wx - 0.12, 0.0), (wx + 0.12, 0.0), (wx + 0.12, 0.35), (wx - 0.12, 0.35)]),
            (25, 25, 27),
            roundness=0.5,
            texture=0.1,
        )
    belt = 0.62 * height
    s.paint(
        s.poly(
            [
                (x0, 0.2),
                (x0 + width, 0.2),
                (x0 + width, belt),
                (x0 + width - 0.2, height),
                (x0 + 0.2, height),
                (x0, belt),
            ]
        ),
        colour,
        roundness=0.3,
        gloss=0.45,
    )
    s.paint(
        s.poly(
            [
                (x0 + 0.12, belt + 0.05),
                (x0 + width - 0.12, belt + 0.05),
                (x0 + width - 0.27, height - 0.05),
                (x0 + 0.27, height - 0.05),
            ]
        ),
        (45, 52, 60),
        roundness=0.1,
        gloss=0.35,
    )
    for lx in (x0 + 0.15, x0 + width - 0.15):
        s.paint(s.ellipse((lx, belt - 0.1), (0.13, 0.06)), (190, 25, 25), gloss=0.5)
    s.paint(
        s.poly(
            [
                (x0 + width / 2 - 0.26, 0.32),
                (x0 + width / 2 + 0.26, 0.32),
                (x0 + width / 2 + 0.26, 0.44),
                (x0 + width / 2 - 0.26, 0.44),
            ]
        ),
        (235, 235, 230),
        roundness=0.0,
    )
    s.paint(s.limb([(x0 + 0.02, 0.25), (x0 + width - 0.02, 0.25)], 0.1), colour * 0.35)
    return s.finish(flip=False)


def _bicycle(rng: np.random.Generator, ppm: float) -> tuple[np.ndarray, float]:
    r = rng.uniform(0.3, 0.36)
    frame = _pick(rng, PAINT)
    s = _Sketch(2 * r * 2.6 + 0.1, 1.15, ppm, rng)
    rear, front = (0.05 + r, r), (0.05 + r + 2.3 * r + 0.3, r)
    for c in (rear, front):
        s.paint(s.ring(c, r, r - 0.035), (30, 30, 30), texture=0.2)
        s.paint(s.ring(c, r - 0.035, r - 0.05), (170, 170, 175), gloss=0.5)
        for k in range(8):
            a = k * math.pi / 8
            p = (c[0] + (r - 0.05) * math.cos(a), c[1] + (r - 0.05) * math.sin(a))
            q = (c[0] - (r - 0.05) * math.cos(a), c[1] - (r - 0.05) * math.sin(a))
            s.paint(s.limb([p, q], 0.004), (190, 190, 195))
    crank = (rear[0] + 0.48 * (front[0] - rear[0]), r)
    seat = (rear[0] + 0.3 * (front[0] - rear[0]), r + 0.55)
    head = (front[0] - 0.12, r + 0.5)
    th = 0.03
    for a, b in (
        (rear, crank),
        (crank, seat),
        (rear, seat),
        (seat, head),
        (crank, head),
        (head, front),
    ):
        s.paint(s.limb([a, b], th), frame, gloss=0.4)
    s.paint(s.ellipse((seat[0], seat[1] + 0.05), (0.1, 0.03)), (25, 25, 25))
    s.paint(
        s.limb(
            [
                (head[0], head[1]),
                (head[0] - 0.02, head[1] + 0.12),
                (head[0] - 0.15, head[1] + 0.14),
            ],
            0.022,
        ),
        (40, 40, 40),
    )
    s.paint(s.ellipse(crank, (0.07, 0.07)), (80, 80, 85), gloss=0.4)
    return s.finish()


PROCEDURAL: dict[
    str, tuple[str, Callable[[np.random.Generator, float], tuple[np.ndarray, float]]]
] = {
    "person_standing": ("humans", lambda rng, ppm: _person(rng, ppm, "standing")),
    "person_walking": ("humans", lambda rng, ppm: _person(rng, ppm, "walking")),
    "person_sitting": ("humans", lambda rng, ppm: _person(rng, ppm, "sitting")),
    "person_lying": ("humans", lambda rng, ppm: _person(rng, ppm, "lying")),
    "child": ("humans", lambda rng, ppm: _person(rng, ppm, "child")),
    **{k: ("animals", (lambda kind: lambda rng, ppm: _animal(rng, ppm, kind))(k)) for k in ANIMALS},
    "cardboard_box": ("objects", lambda rng, ppm: _box(rng, ppm, crate=False)),
    "crate": ("objects", lambda rng, ppm: _box(rng, ppm, crate=True)),
    "sofa": ("objects", _sofa),
    "chair": ("objects", _chair),
    "rock": ("objects", _rock),
    "branch": ("objects", _branch),
    "shopping_trolley": ("objects", _trolley),
    "barrel": ("objects", _barrel),
    "suitcase": ("objects", _suitcase),
    "tyre": ("objects", _tyre),
    "wheelie_bin": ("objects", _bin),
    "traffic_cone": ("objects", _cone),
    "car": ("vehicles", lambda rng, ppm: _car(rng, ppm, van=False)),
    "van": ("vehicles", lambda rng, ppm: _car(rng, ppm, van=True)),
    "car_rear": ("vehicles", _car_rear),
    "bicycle": ("vehicles", _bicycle),
}


def draw_obstacle(name: str, rng: np.random.Generator, *, px_per_m: float = 150.0) -> Obstacle:
    """Draw one procedural cut-out of category `name` (a key of PROCEDURAL).

    Args:
        name: category, e.g. "person_walking", "cow", "barrel".
        rng: generator for every choice (size, colours, pose details, textures).
        px_per_m: drawing resolution; large objects are drawn coarser to bound the canvas.

    Raises:
        KeyError: unknown category (the message lists the known ones).
    """
    if name not in PROCEDURAL:
        raise KeyError(
            f"unknown obstacle category {name!r}; known: {', '.join(sorted(PROCEDURAL))}"
        )
    group, fn = PROCEDURAL[name]
    rgba, width_m = fn(rng, px_per_m)
    category = "person" if name.startswith(("person", "child")) else name
    return Obstacle(rgba, width_m, category, group, f"procedural:{name}")


def sample_procedural(rng: np.random.Generator, *, px_per_m: float = 150.0) -> Obstacle:
    """Draw one procedural obstacle with the seed's group weights, without building a bank.

    The group is drawn 2:2:1:1 (humans, animals, objects, vehicles), then a drawing uniformly
    within it (the five human poses share the humans group).
    """
    weights = np.array([GROUP_WEIGHTS[g] for g in GROUPS], np.float64)
    group = GROUPS[int(rng.choice(len(GROUPS), p=weights / weights.sum()))]
    names = sorted(n for n, (g, _) in PROCEDURAL.items() if g == group)
    return draw_obstacle(names[int(rng.integers(len(names)))], rng, px_per_m=px_per_m)


def _bundled_obstacles(rng: np.random.Generator) -> list[Obstacle]:
    """The scikit-image horse silhouette with a textured coat, and matplotlib's parcel icon."""
    import cv2
    from skimage import data

    out = []
    silhouette = ~data.horse()  # True = horse
    h, w = silhouette.shape
    s = _Sketch(w / 100.0, h / 100.0, 100.0, rng)
    mask = cv2.resize(
        silhouette.astype(np.uint8) * 255,
        (s.w - 2 * s.pad, s.h - 2 * s.pad),
        interpolation=cv2.INTER_LINEAR,
    )
    canvas = np.zeros((s.h, s.w), np.uint8)
    canvas[s.pad : s.h - s.pad, s.pad : s.w - s.pad] = mask
    for coat in ((110, 60, 30), (40, 30, 25)):
        s.rgb[:] = 0
        s.alpha[:] = 0
        s.paint(canvas, _jitter(rng, coat), texture=0.1, coarse=0.08, roundness=0.6)
        rgba, _ = s.finish(flip=False)
        # The silhouette is a horse about 2.4 m nose to tail; its bbox width is the horse's length.
        out.append(Obstacle(rgba, 2.4, "horse", "animals", "bundled:skimage.horse"))
    try:
        import matplotlib.cbook as cbook

        from core.io.images import read_rgba

        path = cbook.get_sample_data("Minduka_Present_Blue_Pack.png", asfileobj=False)
        rgba = read_rgba(path)
        if rgba[..., 3].any() and not rgba[..., 3].all():
            out.append(Obstacle(_trim(rgba), 0.5, "parcel", "objects", "bundled:matplotlib.parcel"))
    except Exception:  # noqa: BLE001 - an optional extra; matplotlib sample data may be absent
        pass
    return out
