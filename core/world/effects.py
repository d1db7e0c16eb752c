"""Photometric effects as pure functions with explicit parameters.

Float images are (H, W, 3) float32 in [0, 1] (values may exceed 1 before `to_uint8`); uint8 images
are (H, W, 3) uint8. Every function returns a new array of the same shape and dtype as its input
(float32 in -> float32 out, uint8 in -> uint8 out) and never changes its input. Lengths are in
pixels of the array they act on; the renderer converts frame-pixel parameters to window pixels.
"""

from __future__ import annotations

import math

import numpy as np


def _as_float(image: np.ndarray) -> tuple[np.ndarray, bool]:
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0, True
    if image.dtype not in (np.float32, np.float64):
        raise ValueError(f"image must be uint8 or float, got {image.dtype}")
    return image.astype(np.float32, copy=True), False


def _back(image: np.ndarray, was_uint8: bool) -> np.ndarray:
    return to_uint8(image) if was_uint8 else image.astype(np.float32)


def _check_rgb(image: np.ndarray) -> None:
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {image.shape}")


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] -> uint8 (clipped, rounded)."""
    return np.clip(np.rint(np.asarray(image, np.float32) * 255.0), 0, 255).astype(np.uint8)


def fog(
    image: np.ndarray, depth_m: np.ndarray, density: float, colour: tuple[float, float, float]
) -> np.ndarray:
    """Blend towards `colour` by Beer-Lambert transmission exp(-density * depth).

    Args:
        image: (H, W, 3) uint8 or float.
        depth_m: (H, W) distance in metres (inf fades fully to the fog colour).
        density: extinction per metre (>= 0); visibility is about 3 / density.
        colour: fog colour, RGB in [0, 1].
    """
    _check_rgb(image)
    if density < 0:
        raise ValueError(f"fog density must be >= 0, got {density}")
    work, was_uint8 = _as_float(image)
    transmission = np.exp(-density * np.nan_to_num(depth_m, nan=np.inf, posinf=1e9))
    transmission = transmission.astype(np.float32)[..., None]
    out = work * transmission + np.asarray(colour, np.float32) * (1.0 - transmission)
    return _back(out, was_uint8)


def exposure_gamma(image: np.ndarray, exposure: float = 1.0, gamma: float = 1.0) -> np.ndarray:
    """Apply clip(exposure * image, 0, 1) ** gamma (gamma < 1 brightens mid-tones)."""
    _check_rgb(image)
    if exposure <= 0 or gamma <= 0:
        raise ValueError(f"exposure and gamma must be > 0, got {exposure}, {gamma}")
    work, was_uint8 = _as_float(image)
    out = np.clip(work * exposure, 0.0, 1.0) ** gamma
    return _back(out, was_uint8)


def tone_contrast(image: np.ndarray, contrast: float = 1.0, pivot: float = 0.3) -> np.ndarray:
    """S-shaped tone curve on the luma with slope `contrast` at `pivot`; colours keep their hue.

    Camera picture styles differ this way: a punchy tone curve (contrast > 1) or a flat video
    profile (< 1). The curve maps luma L to pivot * (L / pivot) ** contrast below the pivot and
    the same mirrored about (1, 1) above it: 0 stays 0, 1 stays 1, shadows deepen without being
    crushed to black and highlights approach white without a hard clip. Each pixel's RGB is
    scaled by new L / old L, so chromaticity and HSV saturation stay as they were (a per-channel
    curve would also saturate every colour). The pivot 0.3 is about the level of sunlit ballast
    in the world, so a crop of track mostly changes its spread, not its level.

    Args:
        image: (H, W, 3); values are clipped to [0, 1] first.
        contrast: slope at the pivot, > 0 (1 = unchanged).
        pivot: the luma left in place, in (0, 1).
    """
    _check_rgb(image)
    if contrast <= 0 or not 0.0 < pivot < 1.0:
        raise ValueError(f"contrast must be > 0 and pivot in (0, 1), got {contrast}, {pivot}")
    if contrast == 1.0:
        return image.copy()
    work, was_uint8 = _as_float(image)
    work = np.clip(work, 0.0, 1.0)
    luma = work @ np.array([0.299, 0.587, 0.114], np.float32)  # (H, W)
    low = pivot * (luma / pivot) ** contrast
    high = 1.0 - (1.0 - pivot) * (np.clip(1.0 - luma, 0.0, None) / (1.0 - pivot)) ** contrast
    curved = np.where(luma < pivot, low, high)
    ratio = np.where(luma > 1e-6, curved / np.maximum(luma, 1e-6), 1.0).astype(np.float32)
    return _back(np.clip(work * ratio[..., None], 0.0, 1.0), was_uint8)


def colour_cast(
    image: np.ndarray, gains: tuple[float, float, float], saturation: float = 1.0
) -> np.ndarray:
    """Per-channel gains (white balance error) and a saturation change about the luminance."""
    _check_rgb(image)
    work, was_uint8 = _as_float(image)
    out = work * np.asarray(gains, np.float32)
    if saturation != 1.0:
        luma = (out @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
        out = luma + saturation * (out - luma)
    return _back(np.clip(out, 0.0, None), was_uint8)


def vignette(
    image: np.ndarray,
    strength: float,
    x: np.ndarray | None = None,
    y: np.ndarray | None = None,
    frame_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """Darken towards the corners: gain = 1 - strength * r^2 (r = 1 at a frame corner).

    Args:
        image: (H, W, 3).
        strength: 0 (none) .. 1.
        x: (H, W) frame column of each pixel (for a window of a larger frame); default the
            image's own pixel grid.
        y: (H, W) frame row of each pixel.
        frame_size: (width, height) of the frame those coordinates live in; default the image.
    """
    _check_rgb(image)
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"vignette strength must lie in [0, 1], got {strength}")
    h, w = image.shape[:2]
    if x is None or y is None:
        y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    fw, fh = (w, h) if frame_size is None else frame_size
    nx = (x - (fw - 1) / 2.0) / (fw / 2.0)
    ny = (y - (fh - 1) / 2.0) / (fh / 2.0)
    r2 = (nx * nx + ny * ny) / 2.0
    work, was_uint8 = _as_float(image)
    out = work * (1.0 - strength * r2)[..., None].astype(np.float32)
    return _back(out, was_uint8)


def gaussian_blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Isotropic defocus blur (sigma <= 0.05 px: unchanged copy)."""
    import cv2

    _check_rgb(image)
    if sigma_px <= 0.05:
        return image.copy()
    work, was_uint8 = _as_float(image)
    out = cv2.GaussianBlur(work, (0, 0), sigmaX=sigma_px, borderType=cv2.BORDER_REFLECT)
    return _back(out, was_uint8)


def unsharp_mask(image: np.ndarray, amount: float, radius_px: float = 1.0) -> np.ndarray:
    """In-camera sharpening: image + amount * (image - Gaussian blur of radius `radius_px`).

    Cameras sharpen their output (stronger in cheap and video cameras), which leaves light and
    dark halos along edges and lifts fine texture; amount 0 or a radius under 0.2 px (a frame
    sharpened at 1 px, seen much reduced) leaves the image as it is.
    """
    import cv2

    _check_rgb(image)
    if amount < 0 or radius_px < 0:
        raise ValueError(f"sharpening amount and radius must be >= 0, got {amount}, {radius_px}")
    if amount == 0 or radius_px < 0.2:
        return image.copy()
    work, was_uint8 = _as_float(image)
    soft = cv2.GaussianBlur(work, (0, 0), sigmaX=radius_px, borderType=cv2.BORDER_REFLECT)
    # The camera writes its output after sharpening: overshoots clip at black and white.
    return _back(np.clip(work + amount * (work - soft), 0.0, 1.0), was_uint8)


def down_up(image: np.ndarray, factor: float, *, cubic: bool = False) -> np.ndarray:
    """Shrink by `factor` (area averaging) and enlarge back: the softness of low-resolution video.

    Args:
        image: (H, W, 3) uint8 or float.
        factor: > 1; detail finer than `factor` px is lost.
        cubic: enlarge bicubically (else bilinearly).
    """
    import cv2

    _check_rgb(image)
    if factor <= 1.0:
        raise ValueError(f"down-up factor must be > 1, got {factor}")
    height, width = image.shape[:2]
    small = cv2.resize(
        image,
        (max(1, round(width / factor)), max(1, round(height / factor))),
        interpolation=cv2.INTER_AREA,
    )
    method = cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR
    return cv2.resize(small, (width, height), interpolation=method)


def linear_motion_blur(image: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    """Box blur along a line of `length_px` at `angle_deg` (0 = horizontal)."""
    import cv2

    _check_rgb(image)
    if length_px < 1.0:
        return image.copy()
    size = int(math.ceil(length_px)) | 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    dx, dy = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    for t in np.linspace(-length_px / 2.0, length_px / 2.0, 4 * size):
        kernel[int(round(c + t * dy)), int(round(c + t * dx))] = 1.0
    kernel /= kernel.sum()
    work, was_uint8 = _as_float(image)
    out = cv2.filter2D(work, -1, kernel, borderType=cv2.BORDER_REFLECT)
    return _back(out, was_uint8)


def zoom_blur(
    image: np.ndarray, strength: float, centre_xy: tuple[float, float], steps: int | None = None
) -> np.ndarray:
    """Radial blur of a forward-moving camera: average of copies scaled about `centre_xy`.

    Args:
        image: (H, W, 3).
        strength: total relative scale change (0.01 = 1 %); a pixel at distance r from the centre
            is smeared over r * strength px.
        centre_xy: focus of expansion (usually the vanishing point of the track), array px.
        steps: number of scaled copies; None: about one per 1.5 px of the longest smear in the
            array (6 to 24), so a long smear is a streak, not a few ghost copies.
    """
    import cv2

    _check_rgb(image)
    if strength <= 0:
        return image.copy()
    work, was_uint8 = _as_float(image)
    h, w = work.shape[:2]
    acc = np.zeros_like(work)
    cx, cy = centre_xy
    if steps is None:
        reach = max(math.hypot(x - cx, y - cy) for x in (0, w - 1) for y in (0, h - 1))
        steps = int(np.clip(math.ceil(reach * strength / 1.5), 6, 24))
    for k in range(steps):
        scale = 1.0 - strength * k / max(steps - 1, 1)
        matrix = np.array([[scale, 0, cx * (1 - scale)], [0, scale, cy * (1 - scale)]], np.float32)
        acc += cv2.warpAffine(
            work, matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
    return _back(acc / steps, was_uint8)


def shade(image: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Multiply by a per-pixel illumination gain (H, W) (shadows, headlights, night)."""
    _check_rgb(image)
    work, was_uint8 = _as_float(image)
    return _back(work * np.asarray(gain, np.float32)[..., None], was_uint8)


def headlight_gain(
    ground_x: np.ndarray,
    ground_y: np.ndarray,
    strength: float,
    *,
    half_angle_deg: float = 9.0,
    range_m: float = 60.0,
) -> np.ndarray:
    """Illumination of ground points by the train's headlights (a cone along +Y).

    Args:
        ground_x: world X in metres of the lit points (NaN: unlit).
        ground_y: world Y in metres of the lit points.
        strength: gain at the brightest spot.
        half_angle_deg: cone half-width (Gaussian falloff).
        range_m: distance at which the light has dropped to a quarter (inverse-square-like).

    Returns:
        Array of ground_x's shape, float32 >= 0.
    """
    x = np.nan_to_num(np.asarray(ground_x, np.float32), nan=0.0)
    y = np.nan_to_num(np.asarray(ground_y, np.float32), nan=-1.0)
    ahead = y > 0.5
    angle = np.arctan2(np.abs(x), np.maximum(y, 0.5))
    cone = np.exp(-((angle / math.radians(half_angle_deg)) ** 2))
    # Rises over the first few metres (the lamps sit low) and falls off with distance squared.
    falloff = (y / (y + 6.0)) / (1.0 + (y / range_m) ** 2)
    return np.where(ahead, strength * cone * falloff, 0.0).astype(np.float32)


def rain_streaks(
    image: np.ndarray,
    streaks: np.ndarray,
    *,
    offset_xy: tuple[float, float] = (0.0, 0.0),
    scale: tuple[float, float] = (1.0, 1.0),
    colour: tuple[float, float, float] = (0.8, 0.82, 0.85),
) -> np.ndarray:
    """Draw translucent rain streaks given in frame coordinates.

    Args:
        image: (H, W, 3).
        streaks: (N, 5) rows (x0, y0, x1, y1, alpha) in frame px; alpha in [0, 1].
        offset_xy: frame point that maps to array (0, 0) (see scale).
        scale: frame -> array mapping, array = (frame - offset_xy) * scale.
        colour: streak colour.
    """
    import cv2

    _check_rgb(image)
    work, was_uint8 = _as_float(image)
    if len(streaks) == 0:
        return _back(work, was_uint8)
    h, w = work.shape[:2]
    layer = np.zeros((h, w), np.float32)
    sx, sy = scale
    ox, oy = offset_xy
    for x0, y0, x1, y1, alpha in streaks:
        p0 = (int(round(((x0 - ox) * sx) * 16)), int(round(((y0 - oy) * sy) * 16)))
        p1 = (int(round(((x1 - ox) * sx) * 16)), int(round(((y1 - oy) * sy) * 16)))
        cv2.line(layer, p0, p1, float(alpha), 1, cv2.LINE_AA, shift=4)
    layer = np.clip(layer, 0.0, 1.0)[..., None]
    out = work * (1.0 - layer) + np.asarray(colour, np.float32) * layer
    return _back(out, was_uint8)


def make_rain_streaks(
    seed: int, frame_size: tuple[int, int], amount: float, angle_deg: float
) -> np.ndarray:
    """Random streaks for a whole frame: (N, 5) rows (x0, y0, x1, y1, alpha), frame px."""
    w, h = frame_size
    rng = np.random.default_rng(seed)
    n = int(amount * 1500 * (w * h) / (1920 * 1080))
    x = rng.uniform(0, w, n)
    y = rng.uniform(0, h, n)
    length = rng.uniform(0.015, 0.06, n) * h
    ang = math.radians(angle_deg) + rng.normal(0, 0.03, n)
    alpha = rng.uniform(0.08, 0.3, n)
    return np.stack([x, y, x + length * np.sin(ang), y + length * np.cos(ang), alpha], axis=1)


def sensor_noise(
    image: np.ndarray, rng: np.random.Generator, sigma: float, shot: float = 0.0
) -> np.ndarray:
    """Add Gaussian read noise (std `sigma` in 0..255 units) and signal-dependent shot noise.

    Shot noise has variance shot * intensity (intensity in 0..255 units), an approximation of
    Poisson photon noise; it is drawn as a Gaussian for speed.
    """
    _check_rgb(image)
    if sigma < 0 or shot < 0:
        raise ValueError(f"noise sigma and shot must be >= 0, got {sigma}, {shot}")
    work, was_uint8 = _as_float(image)
    h, w = work.shape[:2]
    std = np.sqrt((sigma / 255.0) ** 2 + shot * np.clip(work, 0, 1) / 255.0)
    # Mostly luminance noise with a little chroma noise, as after a camera's demosaicing.
    luma_noise = rng.standard_normal((h, w, 1), dtype=np.float32)
    chroma_noise = rng.standard_normal((h, w, 3), dtype=np.float32)
    out = work + std * (0.8 * luma_noise + 0.6 * chroma_noise)
    return _back(out, was_uint8)


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """JPEG encode/decode round trip at `quality` (1..100) with 4:2:0 chroma subsampling."""
    import cv2

    _check_rgb(image)
    if not 1 <= quality <= 100:
        raise ValueError(f"jpeg quality must lie in 1..100, got {quality}")
    work_uint8 = image if image.dtype == np.uint8 else to_uint8(image)
    ok, data = cv2.imencode(".jpg", work_uint8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy()
    if image.dtype == np.uint8:
        return decoded
    return decoded.astype(np.float32) / 255.0
