"""Textures for the railway world: scikit-image photographs and procedural noise, as mip chains.

Every texture is a tileable greyscale float32 image in [0, 1] with a power-of-two side, stored as
a mip chain (each level the 2x2 mean of the one below) so that far-field lookups are filtered by
the pixel footprint instead of aliasing. Loading happens on first use and is cached per process
(nothing heavy runs at import time).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

TEXTURE_SIDE = 512


@dataclass(frozen=True, slots=True, eq=False)
class MipTexture:
    """A tileable greyscale texture with its mip chain.

    Attributes:
        levels: float32 images in [0, 1], side 2^k down to 1 (each the 2x2 mean of the previous).
    """

    levels: tuple[np.ndarray, ...]

    @classmethod
    def from_image(cls, image: np.ndarray) -> MipTexture:
        side = image.shape[0]
        if image.ndim != 2 or image.shape[1] != side or side & (side - 1):
            raise ValueError(f"texture must be square with a power-of-two side, got {image.shape}")
        levels = [np.ascontiguousarray(image, dtype=np.float32)]
        while levels[-1].shape[0] > 1:
            a = levels[-1]
            levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
        return cls(tuple(levels))

    @property
    def num_levels(self) -> int:
        return len(self.levels)

    @property
    def side(self) -> int:
        return self.levels[0].shape[0]

    def mean(self) -> float:
        return float(self.levels[-1][0, 0])

    def sample(
        self, x: np.ndarray, y: np.ndarray, footprint: np.ndarray, blend_levels: bool = True
    ) -> np.ndarray:
        """Trilinear lookup at texel coordinates (x, y) of level 0, wrapping around.

        Args:
            x: (N,) float texel column at full resolution.
            y: (N,) float texel row at full resolution.
            footprint: (N,) pixel footprint in level-0 texels (1 = one texel per pixel).
            blend_levels: False rounds to the nearest mip level (bilinear only, half the cost;
                fine for smooth noise, where the level steps cannot be seen).

        Returns:
            (N,) float32 in [0, 1].
        """
        x = np.asarray(x, np.float32).ravel()
        y = np.asarray(y, np.float32).ravel()
        level = np.log2(np.maximum(np.asarray(footprint, np.float32).ravel(), 1.0))
        np.minimum(level, self.num_levels - 1, out=level)
        if not blend_levels:
            level = np.minimum(level + np.float32(0.5), np.float32(self.num_levels - 1))
        base = level.astype(np.int32)
        frac = level - base
        out = np.empty(len(x), np.float32)
        present = np.flatnonzero(np.bincount(base, minlength=self.num_levels))
        # Callers that sort their points by footprint get contiguous level groups (cheap views
        # instead of gathered copies); any order works.
        is_sorted = len(present) == 1 or not (np.diff(base) < 0).any()
        bounds = np.searchsorted(base, present) if is_sorted else None
        for k, lv in enumerate(present):
            if len(present) == 1:
                sel = slice(None)
            elif is_sorted:
                stop = bounds[k + 1] if k + 1 < len(present) else len(base)
                sel = slice(int(bounds[k]), int(stop))
            else:
                sel = np.flatnonzero(base == lv)
            low = self._bilinear(x[sel], y[sel], int(lv))
            if blend_levels and lv + 1 < self.num_levels:
                high = self._bilinear(x[sel], y[sel], int(lv) + 1)
                out[sel] = low + frac[sel] * (high - low)
            else:
                out[sel] = low
        return out

    def _bilinear(self, x: np.ndarray, y: np.ndarray, level: int) -> np.ndarray:
        import cv2

        image = self.levels[level]
        side = image.shape[0]
        if side == 1:
            return np.full(len(x), image[0, 0], np.float32)
        scale = np.float32(2.0**-level)
        n = len(x)
        cols = 1024
        rows = -(-n // cols)
        # Wrap first: cv2.remap works in fixed point and needs small coordinates. Buffers are
        # padded to whole rows of `cols` (remap wants 2-D maps with < 32767 rows per call).
        xs = np.zeros(rows * cols, np.float32)
        ys = np.zeros(rows * cols, np.float32)
        np.multiply(x, scale, out=xs[:n])
        np.multiply(y, scale, out=ys[:n])
        xs[:n] -= np.float32(0.5)
        ys[:n] -= np.float32(0.5)
        np.mod(xs, np.float32(side), out=xs)
        np.mod(ys, np.float32(side), out=ys)
        out = np.empty(rows * cols, np.float32)
        step = 32000 * cols
        for start in range(0, rows * cols, step):
            stop = min(start + step, rows * cols)
            out[start:stop] = cv2.remap(
                image,
                xs[start:stop].reshape(-1, cols),
                ys[start:stop].reshape(-1, cols),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_WRAP,
            ).ravel()
        return out[:n]


def _make_tileable(image: np.ndarray) -> np.ndarray:
    """Cross-fade an image with its half-period roll so that opposite edges match."""
    side = image.shape[0]
    ramp = np.abs(np.linspace(-1.0, 1.0, side, dtype=np.float32))
    # Weight 1 for the original at the centre, 0 at the borders, where the rolled copy (whose own
    # centre lies there) takes over; a smooth window keeps the seam invisible.
    w1 = 0.5 + 0.5 * np.cos(np.pi * np.clip(ramp, 0, 1))
    weight = np.minimum(w1[:, None], w1[None, :])
    rolled = np.roll(image, (side // 2, side // 2), axis=(0, 1))
    blended = weight * image + (1.0 - weight) * rolled
    # Cross-fading lowers contrast where the weights mix; restore the original local contrast.
    mix_var = weight**2 + (1.0 - weight) ** 2
    mean = float(image.mean())
    return mean + (blended - mean) / np.sqrt(mix_var)


def _normalise(image: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(image, [0.5, 99.5])
    return np.clip((image - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)


def _skimage_texture(name: str) -> np.ndarray:
    import skimage.data
    from skimage.transform import resize

    image = getattr(skimage.data, name)().astype(np.float32) / 255.0
    if image.ndim == 3:
        image = image[..., :3].mean(axis=2)
    side = min(image.shape[:2])
    image = image[:side, :side]
    if side != TEXTURE_SIDE:
        image = resize(image, (TEXTURE_SIDE, TEXTURE_SIDE), anti_aliasing=True).astype(np.float32)
    return _normalise(_make_tileable(image))


def fractal_noise(seed: int, side: int = 256, beta: float = 2.0, low_cut: int = 1) -> np.ndarray:
    """Tileable fractal (1/f^beta spectrum) noise, normalised to [0, 1].

    Built by shaping white noise in the Fourier domain, so it tiles exactly.

    Args:
        seed: noise seed.
        side: power-of-two side in px.
        beta: spectral exponent (2 ~ natural terrain, 1 ~ rougher).
        low_cut: lowest frequency kept (cycles per tile), removes a tile-sized blob.

    Returns:
        (side, side) float32 in [0, 1].
    """
    rng = np.random.default_rng(seed)
    white = rng.standard_normal((side, side))
    fy = np.fft.fftfreq(side)[:, None] * side
    fx = np.fft.rfftfreq(side)[None, :] * side
    radius = np.sqrt(fx**2 + fy**2)
    spectrum = np.where(radius >= low_cut, 1.0 / np.maximum(radius, 1.0) ** (beta / 2.0), 0.0)
    noise = np.fft.irfft2(np.fft.rfft2(white) * spectrum, s=(side, side))
    return _normalise(noise)


@functools.lru_cache(maxsize=32)
def texture(name: str) -> MipTexture:
    """A named texture's mip chain (cached per process).

    Names: "gravel", "grass", "brick" (scikit-image photographs), "noise0".."noise7" (smooth
    fractal noise, 256 px), "fine0".."fine3" (rougher noise, 512 px), "wood" (grain along x),
    "cobbles", "asphalt", "stones" (cellular crushed-stone relief, ~39 stones per tile side),
    "stones_tone" (a per-stone random value on the same cells, for stone-by-stone colour),
    "leaves" (coverage of ~1000 scattered leaves, ~1/25 of the tile long), "leaves_tone" (a
    per-leaf random value, 0 between leaves) and "paving" (block paving in stretcher bond, 8
    blocks by 16 rows per tile).
    """
    if name in ("gravel", "grass", "brick"):
        return MipTexture.from_image(_skimage_texture(name))
    if name.startswith("noise") and name[5:].isdigit():
        return MipTexture.from_image(fractal_noise(1000 + int(name[5:]), 256, 2.2))
    if name.startswith("fine") and name[4:].isdigit():
        return MipTexture.from_image(fractal_noise(2000 + int(name[4:]), 512, 1.3))
    if name == "wood":
        return MipTexture.from_image(_wood_grain())
    if name == "cobbles":
        return MipTexture.from_image(_cobbles())
    if name == "stones":
        return _ballast_tiles()[0]
    if name == "stones_tone":
        return _ballast_tiles()[1]
    if name == "leaves":
        return _leaf_tiles()[0]
    if name == "leaves_tone":
        return _leaf_tiles()[1]
    if name == "paving":
        return MipTexture.from_image(_block_paving())
    if name == "asphalt":
        rough = fractal_noise(3001, 512, 0.6)
        grain = fractal_noise(3002, 512, 1.8)
        return MipTexture.from_image(_normalise(0.6 * rough + 0.4 * grain))
    raise ValueError(f"unknown texture {name!r}")


def _wood_grain() -> np.ndarray:
    side = TEXTURE_SIDE
    rng = np.random.default_rng(4001)
    # Long grain: noise stretched along x (the sleeper's length), plus cracks.
    base = fractal_noise(4002, side, 1.6)
    stretched = np.repeat(base[:, :: side // 32], side // 32, axis=1)
    stretched = np.roll(stretched, rng.integers(0, side), axis=1)
    fine = fractal_noise(4003, side, 1.0)
    wood = 0.55 * stretched + 0.3 * fine + 0.15 * base
    rows = rng.choice(side, size=10, replace=False)
    wood[rows] *= 0.55
    return _normalise(_make_tileable(wood))


def _cobbles() -> np.ndarray:
    side = TEXTURE_SIDE
    rng = np.random.default_rng(5001)
    # Jittered grid of setts; each pixel's brightness falls off to dark mortar joints.
    cells = 24
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float32) * (cells / side)
    row = np.floor(yy)
    xx = xx + 0.5 * (row % 2)
    fx = xx - np.floor(xx)
    fy = yy - row
    edge = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy))
    stone_tone = rng.uniform(0.45, 0.95, size=(cells + 1, cells + 1)).astype(np.float32)
    tone = stone_tone[row.astype(int) % cells, np.floor(xx).astype(int) % cells]
    bevel = np.clip(edge / 0.12, 0.0, 1.0) ** 0.5
    image = tone * bevel + 0.15 * fractal_noise(5002, side, 1.2)
    return _normalise(image)


def _ballast_cells(cells: int = 32, seed: int = 6001) -> tuple[np.ndarray, np.ndarray]:
    """Tileable cellular (Worley) field of crushed stones on a TEXTURE_SIDE grid.

    Feature points sit one or two per cell of a jittered `cells` x `cells` grid that wraps
    around, so the tile repeats seamlessly. For each texel the nearest (F1) and second nearest
    (F2) points give the stone it belongs to and how far it is from the crevice to the next
    stone (F2 - F1).

    Returns:
        (shade, tone): two (TEXTURE_SIDE, TEXTURE_SIDE) float32 images in [0, 1]; shade is the
        lit stone relief (bright tops, dark crevices), tone a per-stone random value (0.5 in the
        crevices) used to vary the colour stone by stone.
    """
    side = TEXTURE_SIDE
    rng = np.random.default_rng(seed)
    # Up to two stones per cell (the second in ~half the cells) mixes large and small stones, as
    # in a real 30-60 mm grading.
    per_cell = 2
    jitter = rng.uniform(0.05, 0.95, size=(per_cell, cells, cells, 2)).astype(np.float32)
    present = np.ones((per_cell, cells, cells), bool)
    present[1] = rng.random((cells, cells)) < 0.5
    stone_value = rng.uniform(0.0, 1.0, size=(per_cell, cells, cells)).astype(np.float32)
    stone_tone = rng.uniform(0.0, 1.0, size=(per_cell, cells, cells)).astype(np.float32)
    # Stones are angular, not round: squash each one along a random direction.
    angle = rng.uniform(0.0, np.pi, size=(per_cell, cells, cells)).astype(np.float32)
    stretch = rng.uniform(1.0, 1.6, size=(per_cell, cells, cells)).astype(np.float32)
    pos = (np.arange(side, dtype=np.float32) + 0.5) * (cells / side)
    py, px = np.meshgrid(pos, pos, indexing="ij")
    cy, cx = np.floor(py).astype(np.int32), np.floor(px).astype(np.int32)
    best = np.full((side, side), np.inf, np.float32)
    second = np.full((side, side), np.inf, np.float32)
    owner = np.zeros((side, side, 3), np.int32)
    for k in range(per_cell):
        for oy in (-1, 0, 1):
            for ox in (-1, 0, 1):
                ny, nx = cy + oy, cx + ox
                wy, wx = ny % cells, nx % cells
                fy = ny + jitter[k, wy, wx, 0] - py
                fx = nx + jitter[k, wy, wx, 1] - px
                a = angle[k, wy, wx]
                along = fx * np.cos(a) + fy * np.sin(a)
                across = -fx * np.sin(a) + fy * np.cos(a)
                dist = np.hypot(along / stretch[k, wy, wx], across)
                dist = np.where(present[k, wy, wx], dist, np.inf)
                closer = dist < best
                second = np.where(closer, best, np.minimum(second, dist))
                best = np.where(closer, dist, best)
                owner[closer] = np.stack(
                    [np.full(int(closer.sum()), k), wy[closer], wx[closer]], axis=1
                )
    gap = second - best  # 0 on the crevice between two stones
    relief = np.clip(gap / 0.4, 0.0, 1.0) ** 0.6  # domed stone, steep sides
    crevice = np.clip(gap / 0.25, 0.0, 1.0) ** 1.2
    value = stone_value[owner[..., 0], owner[..., 1], owner[..., 2]]
    # Lit top from the upper left of the tile; the texture is rotated per scene anyway.
    gy, gx = np.gradient(relief)
    directional = np.clip(0.5 - 6.0 * (gx + gy), 0.0, 1.0)
    grain = fractal_noise(6002, side, 0.8)
    shade = crevice * (0.3 + 0.7 * relief) * (0.3 + 0.7 * value)
    shade = shade * (0.75 + 0.35 * directional) + 0.08 * (grain - 0.5)
    tone = 0.5 + (stone_tone[owner[..., 0], owner[..., 1], owner[..., 2]] - 0.5) * crevice
    return _normalise(shade), tone.astype(np.float32)


@functools.lru_cache(maxsize=1)
def _ballast_tiles() -> tuple[MipTexture, MipTexture]:
    shade, tone = _ballast_cells()
    return MipTexture.from_image(shade), MipTexture.from_image(tone)


def _leaf_cells(count: int = 1000, seed: int = 7001) -> tuple[np.ndarray, np.ndarray]:
    """Tileable litter of elliptical leaves drawn one over another (later leaves on top).

    Returns:
        (coverage, tone): (TEXTURE_SIDE, TEXTURE_SIDE) float32 in [0, 1]; coverage is 1 on a
        leaf (anti-aliased edges), tone the leaf's own random value (0 between leaves).
    """
    import cv2

    side = TEXTURE_SIDE
    rng = np.random.default_rng(seed)
    cover = np.zeros((side, side), np.float32)
    tone = np.zeros((side, side), np.float32)
    for _ in range(count):
        x, y = rng.uniform(0, side, 2)
        length = rng.uniform(0.025, 0.05) * side / 2.0
        axes = (int(length * 16), int(length * rng.uniform(0.35, 0.6) * 16))
        angle = float(rng.uniform(0, 180))
        value = float(rng.uniform(0.02, 1.0))
        # cv2 blends anti-aliased edges over what is there: later leaves lie on top. Each leaf
        # is drawn at every wrapped position it reaches, so the tile repeats seamlessly.
        for ox in (-side, 0, side):
            for oy in (-side, 0, side):
                cx, cy = x + ox, y + oy
                if -length < cx < side + length and -length < cy < side + length:
                    centre = (int(cx * 16), int(cy * 16))
                    cv2.ellipse(cover, centre, axes, angle, 0, 360, 1.0, -1, cv2.LINE_AA, 4)
                    cv2.ellipse(tone, centre, axes, angle, 0, 360, value, -1, cv2.LINE_AA, 4)
    return np.clip(cover, 0.0, 1.0), tone


@functools.lru_cache(maxsize=1)
def _leaf_tiles() -> tuple[MipTexture, MipTexture]:
    cover, tone = _leaf_cells()
    return MipTexture.from_image(cover), MipTexture.from_image(tone)


def _block_paving() -> np.ndarray:
    """Concrete block paving, stretcher bond: rows of 2:1 blocks offset by half a block."""
    side = TEXTURE_SIDE
    rng = np.random.default_rng(8001)
    cols, rows = 8, 16
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float32)
    row = np.floor(yy * rows / side)
    bx = xx * cols / side + 0.5 * (row % 2)
    fx = bx - np.floor(bx)
    fy = yy * rows / side - row
    # Joint distance in block-height units (blocks are twice as long as they are high).
    edge = np.minimum(np.minimum(fx, 1 - fx) * 2.0, np.minimum(fy, 1 - fy))
    block_tone = rng.uniform(0.55, 0.95, size=(rows, cols)).astype(np.float32)
    tone = block_tone[row.astype(int) % rows, np.floor(bx).astype(int) % cols]
    bevel = np.clip(edge / 0.1, 0.0, 1.0) ** 0.7
    image = tone * (0.25 + 0.75 * bevel) + 0.12 * fractal_noise(8002, side, 1.1)
    return _normalise(image)


@functools.lru_cache(maxsize=8)
def noise_1d(seed: int, length: int = 4096, beta: float = 1.8) -> np.ndarray:
    """Periodic 1-D fractal noise in [-1, 1] (for horizon profiles and tree-line tops)."""
    rng = np.random.default_rng(seed)
    spectrum = np.fft.rfft(rng.standard_normal(length))
    freq = np.arange(len(spectrum), dtype=np.float64)
    spectrum *= np.where(freq > 0, 1.0 / np.maximum(freq, 1.0) ** (beta / 2.0), 0.0)
    signal = np.fft.irfft(spectrum, n=length)
    return (signal / max(np.abs(signal).max(), 1e-9)).astype(np.float32)
