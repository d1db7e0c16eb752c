"""Non-railway training images: what "not railway" means to a PatchClass network.

The paper drew its negatives from 1.28 M ImageNet images. Without ImageNet at hand, a mixture stands
in for it:
    * bundled photographs (scikit-image, scikit-learn, matplotlib samples) seen through random crops
      at random scales, flips, rotations and colour jitter;
    * procedural clutter: gradients, noise fields, polygons, stripes, blobs, text-like marks and the
      procedural obstacle cut-outs (cars, people, animals, ...), layered at random;
    * trackless scenes of the embedded world (same renderer and effects, but no track), so that the
      ground, vegetation and sky around a railway are negatives too and camera effects are no cue;
    * any folder of images (e.g. ImageNet) given by path, searched recursively.

scikit-image's gravel image is left out on purpose: it looks like ballast, which is railway.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

# Bundled photographs that load offline. Gravel is excluded (ballast look-alike, see above).
SKIMAGE_IMAGES = (
    "astronaut",
    "coffee",
    "chelsea",
    "rocket",
    "cat",
    "coins",
    "camera",
    "brick",
    "grass",
    "immunohistochemistry",
    "hubble_deep_field",
    "retina",
    "moon",
    "page",
    "text",
    "clock",
    "colorwheel",
    "cell",
)
MATPLOTLIB_IMAGES = ("grace_hopper.jpg",)


def _to_rgb(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    if arr.dtype != np.uint8:
        arr = np.clip(arr * (255.0 if arr.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    return np.ascontiguousarray(arr[..., :3])


def bundled_photos() -> list[np.ndarray]:
    """Photographs shipped with scikit-image, scikit-learn and matplotlib, as (H, W, 3) uint8.

    Whatever fails to load offline is skipped silently (installations differ).
    """
    images: list[np.ndarray] = []
    try:
        from skimage import data

        for name in SKIMAGE_IMAGES:
            try:
                images.append(_to_rgb(getattr(data, name)()))
            except Exception:  # noqa: BLE001 - some need a download or pooch
                continue
    except ImportError:
        pass
    try:
        from sklearn.datasets import load_sample_images

        images.extend(_to_rgb(img) for img in load_sample_images().images)
    except Exception:  # noqa: BLE001 - optional source
        pass
    try:
        import matplotlib.cbook as cbook

        from core.io.images import read_image

        for name in MATPLOTLIB_IMAGES:
            try:
                images.append(read_image(cbook.get_sample_data(name, asfileobj=False)))
            except Exception:  # noqa: BLE001 - optional source
                continue
    except ImportError:
        pass
    return images


def colour_jitter(image: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Random brightness, contrast, saturation, hue rotation and occasional greyscale / tint.

    Args:
        image: (H, W, 3) uint8.
        rng: the caller's generator.
        strength: 0 = identity, 1 = the default ranges.

    Returns:
        (H, W, 3) uint8.
    """
    import cv2

    img = image.astype(np.float32)
    if rng.random() < 0.35 * strength:
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
        hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + int(rng.integers(0, 180))) % 180).astype(
            np.uint8
        )
        img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).astype(np.float32)
    grey = img.mean(axis=2, keepdims=True)
    saturation = 1.0 + strength * rng.uniform(-0.6, 0.5)
    if rng.random() < 0.1 * strength:
        saturation = 0.0
    img = grey + saturation * (img - grey)
    if rng.random() < 0.15 * strength:  # a colour cast
        img = img * rng.uniform(0.75, 1.25, size=3).astype(np.float32)
    contrast = 1.0 + strength * rng.uniform(-0.4, 0.4)
    mean = float(img.mean())
    img = mean + contrast * (img - mean)
    img = img * (1.0 + strength * rng.uniform(-0.35, 0.3))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def random_view(image: np.ndarray, rng: np.random.Generator, size: int) -> np.ndarray:
    """A random square view of `image`: log-uniform scale, any position, flip, 90° turns.

    Returns:
        (size, size, 3) uint8.
    """
    import cv2

    h, w = image.shape[:2]
    short = min(h, w)
    side = int(round(math.exp(rng.uniform(math.log(max(16, 0.12 * short)), math.log(short)))))
    side = max(8, min(side, short))
    y = int(rng.integers(0, h - side + 1))
    x = int(rng.integers(0, w - side + 1))
    patch = image[y : y + side, x : x + side]
    if rng.random() < 0.5:
        patch = patch[:, ::-1]
    if rng.random() < 0.2:
        patch = np.rot90(patch, k=int(rng.integers(1, 4)))
    interpolation = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(patch), (size, size), interpolation=interpolation)


class NegativeSource:
    """A source of non-railway images. Subclasses implement `sample`."""

    name = "negatives"

    def sample(self, rng: np.random.Generator, size: int = 224) -> np.ndarray:
        """Draw one image.

        Args:
            rng: the caller's generator (all randomness comes from it).
            size: output side in px.

        Returns:
            (size, size, 3) uint8 RGB.
        """
        raise NotImplementedError


class PhotoNegatives(NegativeSource):
    """Random views of a fixed list of photographs (default: the bundled ones)."""

    name = "photos"

    def __init__(self, images: Sequence[np.ndarray] | None = None) -> None:
        self._images = None if images is None else [_to_rgb(i) for i in images]

    @property
    def images(self) -> list[np.ndarray]:
        if self._images is None:
            self._images = bundled_photos()
            if not self._images:
                raise ValueError("no bundled photographs could be loaded")
        return self._images

    def __len__(self) -> int:
        return len(self.images)

    def sample(self, rng: np.random.Generator, size: int = 224) -> np.ndarray:
        image = self.images[int(rng.integers(len(self.images)))]
        return colour_jitter(random_view(image, rng, size), rng)


class FolderNegatives(NegativeSource):
    """Random views of the images in a folder, searched recursively (ImageNet's class folders).

    Files are decoded only when drawn; unreadable files are skipped (up to 10 tries per sample).
    """

    name = "folder"

    def __init__(self, folder: str | Path) -> None:
        from core.io.images import IMAGE_SUFFIXES, ImageError

        root = Path(folder)
        if not root.is_dir():
            raise ImageError(f"{root}: negative image folder does not exist")
        self.paths = sorted(
            p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )
        if not self.paths:
            raise ImageError(f"{root}: no images found (looked for {', '.join(IMAGE_SUFFIXES)})")

    def __len__(self) -> int:
        return len(self.paths)

    def sample(self, rng: np.random.Generator, size: int = 224) -> np.ndarray:
        from core.io.images import ImageError, read_image

        last: Exception | None = None
        for _ in range(10):
            path = self.paths[int(rng.integers(len(self.paths)))]
            try:
                image = read_image(path)
            except ImageError as err:
                last = err
                continue
            return colour_jitter(random_view(image, rng, size), rng, strength=0.5)
        raise ImageError(f"10 unreadable images in a row under the negative folder; last: {last}")


# -- procedural clutter -----------------------------------------------------------------------


def _noise_field(rng: np.random.Generator, size: int, cell: float, octaves: int = 4) -> np.ndarray:
    import cv2

    total = np.zeros((size, size), np.float32)
    amp = 1.0
    for o in range(octaves):
        c = max(cell / 2**o, 1.0)
        n = int(size / c) + 2
        total += amp * cv2.resize(
            rng.standard_normal((n, n)).astype(np.float32),
            (size, size),
            interpolation=cv2.INTER_CUBIC,
        )
        amp *= rng.uniform(0.4, 0.7)
    total -= total.min()
    return total / max(float(total.max()), 1e-6)


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0, 255, 3).astype(np.float32)


def _colourise(field: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Map a [0, 1] field through a random 2–4 stop colour ramp."""
    stops = int(rng.integers(2, 5))
    positions = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, stops - 2)]))
    colours = np.stack([_random_colour(rng) for _ in range(stops)])
    out = np.stack([np.interp(field, positions, colours[:, c]) for c in range(3)], axis=2)
    return out.astype(np.float32)


def _background(rng: np.random.Generator, size: int) -> np.ndarray:
    kind = rng.integers(3)
    if kind == 0:  # linear gradient
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
        a = rng.uniform(0, 2 * np.pi)
        t = np.clip((np.cos(a) * xx + np.sin(a) * yy + 1) / 2, 0, 1)
        return _colourise(t, rng)
    if kind == 1:  # fractal noise (clouds, foliage, fabric, depending on scale)
        return _colourise(_noise_field(rng, size, rng.uniform(4, 80)), rng)
    return np.broadcast_to(_random_colour(rng), (size, size, 3)).astype(np.float32)


def _overlay_polygons(img: np.ndarray, rng: np.random.Generator) -> None:
    import cv2

    size = img.shape[0]
    layer = img.copy()
    for _ in range(int(rng.integers(1, 10))):
        n = int(rng.integers(3, 9))
        centre = rng.uniform(0, size, 2)
        radius = size * rng.uniform(0.05, 0.5)
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        pts = centre + radius * np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(
            0.4, 1, (n, 1)
        )
        colour = tuple(float(c) for c in _random_colour(rng))
        cv2.fillPoly(layer, [np.round(pts * 16).astype(np.int32)], colour, cv2.LINE_AA, 4)
    alpha = rng.uniform(0.6, 1.0)
    img[:] = alpha * layer + (1 - alpha) * img


def _overlay_stripes(img: np.ndarray, rng: np.random.Generator) -> None:
    size = img.shape[0]
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    a = rng.uniform(0, np.pi)
    period = rng.uniform(4, 60)
    warp = _noise_field(rng, size, 60) * rng.uniform(0, 40)
    phase = (np.cos(a) * xx + np.sin(a) * yy + warp) / period * 2 * np.pi
    wave = np.sin(phase)
    wave = (
        (wave > rng.uniform(-0.5, 0.5)).astype(np.float32)
        if rng.random() < 0.5
        else wave * 0.5 + 0.5
    )
    colour = _random_colour(rng)
    strength = rng.uniform(0.3, 1.0)
    img[:] = img * (1 - strength * wave[..., None]) + colour * strength * wave[..., None]


def _overlay_blobs(img: np.ndarray, rng: np.random.Generator) -> None:
    size = img.shape[0]
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    for _ in range(int(rng.integers(2, 25))):
        cx, cy = rng.uniform(0, size, 2)
        r = size * rng.uniform(0.02, 0.25)
        weight = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * r * r))[..., None]
        img[:] = img * (1 - weight) + _random_colour(rng) * weight


def _overlay_text(img: np.ndarray, rng: np.random.Generator) -> None:
    import cv2

    size = img.shape[0]
    layer = np.ascontiguousarray(np.clip(img, 0, 255).astype(np.uint8))
    glyphs = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789#%&@"
    colour = tuple(int(c) for c in _random_colour(rng))
    scale = rng.uniform(0.3, 2.5)
    font = int(
        rng.choice(
            [
                cv2.FONT_HERSHEY_SIMPLEX,
                cv2.FONT_HERSHEY_DUPLEX,
                cv2.FONT_HERSHEY_COMPLEX,
                cv2.FONT_HERSHEY_TRIPLEX,
                cv2.FONT_HERSHEY_SCRIPT_SIMPLEX,
            ]
        )
    )
    thick = int(rng.integers(1, 4))
    line_h = max(8, int(30 * scale))
    for y in range(int(rng.uniform(0, line_h)), size + line_h, line_h):
        text = "".join(
            glyphs[int(i)] for i in rng.integers(0, len(glyphs), int(rng.integers(3, 30)))
        )
        x = int(rng.uniform(-size / 2, size / 2))
        cv2.putText(layer, text, (x, y), font, scale, colour, thick, cv2.LINE_AA)
    img[:] = layer.astype(np.float32)


class ProceduralNegatives(NegativeSource):
    """Layered procedural clutter: a background plus 1–3 overlays, some with obstacle cut-outs.

    Args:
        obstacle_seed: seed of the small procedural obstacle bank pasted as "cartoon objects";
            None disables them.
    """

    name = "procedural"

    def __init__(self, obstacle_seed: int | None = 0) -> None:
        self.obstacle_seed = obstacle_seed
        self._bank = None

    def _objects(self, img: np.ndarray, rng: np.random.Generator) -> None:
        import cv2

        if self.obstacle_seed is None:
            return
        if self._bank is None:
            from core.world.obstacles import ObstacleBank

            self._bank = ObstacleBank.procedural(self.obstacle_seed)
        size = img.shape[0]
        for _ in range(int(rng.integers(1, 4))):
            rgba = self._bank.sample(rng).rgba
            scale = size * rng.uniform(0.3, 1.2) / max(rgba.shape[:2])
            new = (max(2, int(rgba.shape[1] * scale)), max(2, int(rgba.shape[0] * scale)))
            obj = cv2.resize(rgba, new, interpolation=cv2.INTER_AREA).astype(np.float32)
            obj[..., :3] = colour_jitter(np.clip(obj[..., :3], 0, 255).astype(np.uint8), rng)
            x = int(rng.integers(-new[0] // 2, size - new[0] // 2))
            y = int(rng.integers(-new[1] // 2, size - new[1] // 2))
            x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + new[0], size), min(y + new[1], size)
            if x1 <= x0 or y1 <= y0:
                continue
            part = obj[y0 - y : y1 - y, x0 - x : x1 - x]
            a = part[..., 3:] / 255.0
            img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - a) + part[..., :3] * a

    def sample(self, rng: np.random.Generator, size: int = 224) -> np.ndarray:
        import cv2

        img = _background(rng, size).copy()
        overlays: list[Callable[[np.ndarray, np.random.Generator], None]] = [
            _overlay_polygons,
            _overlay_stripes,
            _overlay_blobs,
            _overlay_text,
            self._objects,
        ]
        for i in rng.choice(len(overlays), size=int(rng.integers(1, 4)), replace=False):
            overlays[int(i)](img, rng)
        if rng.random() < 0.3:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 2.5))
        img = img + rng.normal(0, rng.uniform(0, 8), img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


class SceneNegatives(NegativeSource):
    """Random windows of trackless world scenes, rendered lazily into a pool (renders are slow).

    The first `pool_size` samples each render a new window of a new scene (scene seed from `rng`);
    later samples reuse a pooled window with a flip and mild colour jitter. The sequence is
    deterministic for a given sequence of generator states.

    Args:
        pool_size: number of distinct rendered windows kept.
        frame_size: (W, H) of the sampled scenes.
    """

    name = "scenes"

    def __init__(self, pool_size: int = 64, frame_size: tuple[int, int] = (1920, 1080)) -> None:
        if pool_size < 1:
            raise ValueError(f"pool_size must be >= 1, got {pool_size}")
        self.pool_size = pool_size
        self.frame_size = frame_size
        self.pool: list[np.ndarray] = []

    def render_window(self, rng: np.random.Generator, size: int) -> np.ndarray:
        from core.world.render import render
        from core.world.scene import sample_scene

        width, height = self.frame_size
        spec = sample_scene(
            int(rng.integers(2**31 - 1)), width=width, height=height, with_track=False
        )
        side = float(np.exp(rng.uniform(np.log(96), np.log(min(width, height) * 0.9))))
        # Two thirds of windows in the lower half: that is where rail crops see the ground.
        low = rng.random() < 0.67
        y_min = height / 2 if low else 0.0
        y0 = rng.uniform(y_min, max(y_min, height - side))
        y0 = min(y0, height - side)
        x0 = rng.uniform(0, width - side)
        window = (x0, y0, x0 + side, y0 + side)
        return render(spec, window=window, out_size=(size, size)).image

    def sample(self, rng: np.random.Generator, size: int = 224) -> np.ndarray:
        if len(self.pool) < self.pool_size:
            image = self.render_window(rng, size)
            self.pool.append(image)
            return image
        image = self.pool[int(rng.integers(len(self.pool)))]
        if image.shape[0] != size:
            import cv2

            image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
        if rng.random() < 0.5:
            image = image[:, ::-1]
        return colour_jitter(np.ascontiguousarray(image), rng, strength=0.4)


class MixedNegatives(NegativeSource):
    """Draw from one of several sources with fixed probabilities."""

    name = "mixed"

    def __init__(self, sources: Sequence[NegativeSource], weights: Sequence[float]) -> None:
        if not sources or len(sources) != len(weights):
            raise ValueError("MixedNegatives needs as many weights as sources (at least one)")
        w = np.asarray(weights, np.float64)
        if np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"weights must be >= 0 with a positive sum, got {list(weights)}")
        self.sources = list(sources)
        self.probabilities = w / w.sum()

    def sample(self, rng: np.random.Generator, size: int = 224) -> np.ndarray:
        return self.sample_labelled(rng, size)[0]

    def sample_labelled(self, rng: np.random.Generator, size: int = 224) -> tuple[np.ndarray, str]:
        """One negative and the name of the source it came from."""
        source = self.sources[int(rng.choice(len(self.sources), p=self.probabilities))]
        out = source.sample(rng, size)
        if out.shape != (size, size, 3) or out.dtype != np.uint8:
            raise ValueError(f"negative source {source.name} returned {out.shape} {out.dtype}")
        return out, source.name


def _renderer_available() -> bool:
    try:
        import core.world.render  # noqa: F401
        import core.world.scene  # noqa: F401
    except ImportError:
        return False
    return True


def default_negatives(
    seed: int,
    image_folder: str | Path | None = None,
    *,
    with_scenes: bool = True,
    scene_pool: int = 64,
    kinds: Sequence[str] = (),
) -> MixedNegatives:
    """The default negative mixture.

    Weights: bundled photos 0.3, procedural clutter 0.35, trackless scenes 0.35 (when the world
    renderer is present). With `image_folder` (e.g. ImageNet), the folder takes 0.5 and the others
    share the rest in the same proportions.

    Args:
        seed: seed of the procedural obstacle bank used inside the clutter.
        image_folder: optional folder of real non-railway photographs.
        with_scenes: include trackless world scenes.
        scene_pool: distinct trackless windows rendered before they are reused (SceneNegatives).
        kinds: keep only these sources ("photos", "procedural", "scenes", "folder"; empty = all),
            their weights renormalised; nothing is built or rendered for the others.

    Raises:
        ValueError: `kinds` keeps none of the available sources.
    """
    makers: list[tuple[str, Callable[[], NegativeSource], float]] = [
        ("photos", PhotoNegatives, 0.3),
        ("procedural", lambda: ProceduralNegatives(obstacle_seed=seed), 0.35),
    ]
    if with_scenes and _renderer_available():
        makers.append(("scenes", lambda: SceneNegatives(pool_size=scene_pool), 0.35))
    if image_folder is not None:
        total = sum(weight for _, _, weight in makers)
        makers = [(name, make, 0.5 * weight / total) for name, make, weight in makers]
        makers.append(("folder", lambda: FolderNegatives(image_folder), 0.5))
    available = [name for name, _, _ in makers]
    wanted = set(kinds) or set(available)
    kept = [(make(), weight) for name, make, weight in makers if name in wanted]
    if not kept:
        raise ValueError(f"negative kinds {sorted(wanted)} keep none of {available}")
    return MixedNegatives([source for source, _ in kept], [weight for _, weight in kept])


_SOURCES: dict[tuple, MixedNegatives] = {}  # one mixture per worker process and configuration


def _negative_item(
    job: tuple[int, int, int, str, int, tuple[str, ...]],
) -> tuple[np.ndarray, str]:
    seed, index, size, folder, n, kinds = job
    key = (seed, folder, n, kinds)
    if key not in _SOURCES:
        # scene_pool = n: every scene draw renders a new window, so no item depends on the
        # draws before it and the set does not depend on how it was split among workers.
        _SOURCES[key] = default_negatives(seed, folder or None, scene_pool=n, kinds=kinds)
    from core.data.parallel import item_rng

    return _SOURCES[key].sample_labelled(item_rng(seed, index), size)


def negative_set(
    seed: int,
    n: int,
    *,
    size: int = 224,
    image_folder: str | Path | None = None,
    kinds: Sequence[str] = (),
    workers: int = 1,
) -> tuple[np.ndarray, list[str]]:
    """`n` negatives from `default_negatives`, item i drawn from its own generator (seed, i).

    `kinds` keeps only some of the mixture's sources (empty = all): a recipe that trains on the
    procedural clutter alone then renders no trackless scenes it would never draw.

    Returns:
        (n, size, size, 3) uint8 images and the name of each one's source ("photos",
        "procedural", "scenes", "folder"); identical for any number of `workers`.
    """
    from core.data.parallel import ordered_map

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    folder = str(image_folder) if image_folder else ""
    kept = tuple(sorted(kinds))
    jobs = ((int(seed), i, int(size), folder, int(n), kept) for i in range(n))
    # Fresh mixtures for every call (forked workers inherit this dict): a scene pool filled by an
    # earlier call would make later items depend on it.
    _SOURCES.clear()
    try:
        images, sources = zip(*ordered_map(_negative_item, jobs, workers), strict=True)
    finally:
        _SOURCES.clear()
    return np.stack(images), list(sources)
