"""FishyRails: paste an obstacle cut-out onto a railway image so that it stands on the track.

A clean re-implementation of seed §1.4 steps 4–15 without the §12 bugs: one generator passed down
(no per-call re-seeding), soft alpha edges always applied after the resize, a depth blur that does
not mix colour channels, no dead glow/histogram code, and objects that stick out of the frame are
clipped instead of crashing. It works on a full frame or directly on a crop of one: `frame_offset`
and `frame_scale` say where the crop lies in the frame, so the frame-dependent effects (zoom motion
blur about the frame centre, depth blur of far objects) come out as they would on the full frame.

Label rule (seed §1.4 step 14, kept on purpose, §12.7): the obstacle label 2 is set wherever the
final (blurred, soft-edged) alpha exceeds 0.01, anywhere in the image, also off the rails. The label
is therefore slightly larger than what the eye sees as the object; it matches the seed's ground
truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from core.world.obstacles import Obstacle, ObstacleBank

OBSTACLE_LABEL = 2
RAIL_LABEL = 1


@dataclass(frozen=True)
class PasteConfig:
    """Knobs of the pasting pipeline; the defaults follow the seed except where noted.

    Attributes:
        gauge_m: metres spanned by the rail distance d; d / gauge_m is pixels per metre (seed 1.5).
        width_jitter: target width drawn from [ref / j, ref · j) with ref = width_m · d / gauge_m.
        gamma_range: γ ~ U(lo, hi) applied as 255 (v / 255)^(1 / γ) to the object.
        brightness_match: fraction of the object/background mean difference removed (seed 0.5).
        x_offset: shift the object by U[-w/2, w/2) px sideways from the midpoint (seed).
        motion_blur: zoom blur about the frame centre, stronger low in the frame (ego motion).
        max_motion_steps: cap of the zoom-blur step count (the seed has none; it reaches ~66 at
            the bottom of a 1080 frame).
        depth_blur: 3x3 (frame px) box blur of far, off-centre, small objects, per channel.
        noise_sigma: σ of the N(0, σ²) colour noise on the object, on the 0–255 scale (seed 1).
        match_noise: not in the seed: raise σ to the background's own noise level (estimated
            around the object), so a clean cut-out is not the only smooth patch in a grainy image.
        soft_edges: erode alpha by 1 px then blur it twice with 3x3, always after the resize.
        contact_shadow: not in the seed: darkening (0 = none) of a soft ellipse under the object's
            foot, so that it stands on the ballast instead of floating over it.
        label_alpha: alpha above which a pixel is labelled obstacle (seed 0.01).
    """

    gauge_m: float = 1.5
    width_jitter: float = 1.3
    gamma_range: tuple[float, float] = (0.9, 1.1)
    brightness_match: float = 0.5
    x_offset: bool = True
    motion_blur: bool = True
    max_motion_steps: int = 60
    depth_blur: bool = True
    noise_sigma: float = 1.0
    match_noise: bool = True
    soft_edges: bool = True
    contact_shadow: float = 0.35
    label_alpha: float = 0.01

    def __post_init__(self) -> None:
        if self.gauge_m <= 0 or self.width_jitter < 1.0:
            raise ValueError("gauge_m must be > 0 and width_jitter >= 1")
        if not 0.0 < self.gamma_range[0] <= self.gamma_range[1]:
            raise ValueError(f"gamma_range must be 0 < lo <= hi, got {self.gamma_range}")
        if not 0.0 <= self.contact_shadow < 1.0 or not 0.0 <= self.brightness_match <= 1.0:
            raise ValueError("contact_shadow must be in [0, 1) and brightness_match in [0, 1]")


@dataclass(frozen=True)
class Pasted:
    """An image with a pasted obstacle.

    Attributes:
        image: (H, W, 3) uint8 composite.
        label: (H, W) uint8: 0 background, 1 rail, 2 obstacle (alpha > label_alpha).
        alpha: (H, W) float32 in [0, 1], the obstacle's final opacity.
        box: (left, top, right, bottom) exclusive of label-2 pixels, None if the object missed the
            image entirely.
        size_px: (w, h) of the object's bounding box in image px after scaling.
        foot_xy: (x, y) image px of the middle of the object's bottom edge.
        category: the obstacle's category.
    """

    image: np.ndarray
    label: np.ndarray
    alpha: np.ndarray
    box: tuple[int, int, int, int] | None
    size_px: tuple[int, int]
    foot_xy: tuple[float, float]
    category: str

    @property
    def obstacle_mask(self) -> np.ndarray:
        """(H, W) uint8 {0, 1}: 1 where the label is 2."""
        return (self.label == OBSTACLE_LABEL).astype(np.uint8)


def _alpha_bbox(alpha: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(alpha > 0)
    if len(xs) == 0:
        raise ValueError("obstacle cut-out is fully transparent")
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _resize_rgba(rgba: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resize with premultiplied alpha (no dark fringes). Returns premultiplied rgb and alpha."""
    import cv2

    alpha = rgba[..., 3].astype(np.float32) / 255.0
    premult = rgba[..., :3].astype(np.float32) * alpha[..., None]
    stack = np.dstack([premult, alpha])
    shrinking = size[0] < rgba.shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    out = cv2.resize(stack, size, interpolation=interpolation)
    return out[..., :3], np.clip(out[..., 3], 0.0, 1.0)


def _soft_edges(alpha: np.ndarray) -> np.ndarray:
    """Seed step 7, generalised to non-binary alpha: 1 px erosion, then two 3x3 box blurs."""
    import cv2

    kernel = np.ones((3, 3), np.uint8)
    eroded = cv2.erode(alpha, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    soft = cv2.blur(eroded, (3, 3), borderType=cv2.BORDER_CONSTANT)
    return cv2.blur(soft, (3, 3), borderType=cv2.BORDER_CONSTANT)


def _noise_level(region: np.ndarray) -> float:
    """Robust per-pixel noise σ of an image region (median absolute deviation of a 3x3 residual)."""
    import cv2

    if region.shape[0] < 3 or region.shape[1] < 3:
        return 0.0
    grey = region.astype(np.float32).mean(axis=2)
    residual = grey - cv2.blur(grey, (3, 3))
    # A 3x3 mean removes 1/9 of white noise's variance: residual σ = σ · sqrt(8/9).
    return float(1.4826 * np.median(np.abs(residual)) / np.sqrt(8.0 / 9.0))


def motion_steps(top_frame_px: float, frame_height: int, max_steps: int) -> int:
    """Zoom-blur step count of seed step 10: 1 above mid-frame, 50 at 80 % of the height."""
    steps = int(50.0 / 0.3 * top_frame_px / frame_height - 50.0 * 0.5 / 0.3)
    return int(np.clip(steps, 1, max(1, max_steps)))


def _zoom_blur(
    stack: np.ndarray, centre_xy: tuple[float, float], steps: int, frame_height: int
) -> np.ndarray:
    """Mean of the canvas zoomed by (H + 2 i) / H, i = 0..steps-1, about `centre_xy` (canvas px)."""
    import cv2

    if steps <= 1:
        return stack
    cx, cy = centre_xy
    h, w = stack.shape[:2]
    total = np.zeros_like(stack)
    for i in range(steps):
        k = (frame_height + 2.0 * i) / frame_height
        # Inverse map: output pixel p samples the input at c + (p - c) / k.
        matrix = np.array([[1 / k, 0, cx - cx / k], [0, 1 / k, cy - cy / k]], dtype=np.float64)
        total += cv2.warpAffine(
            stack,
            matrix,
            (w, h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
    return total / steps


def _contact_shadow(
    shape: tuple[int, int], foot_xy: tuple[float, float], width_px: float, strength: float
) -> np.ndarray:
    """(H, W) float32 multiplicative shading, 1 - strength at the foot, 1 far from it."""
    import cv2

    h, w = shape
    factor = np.ones((h, w), np.float32)
    if strength <= 0 or width_px < 2:
        return factor
    fx, fy = foot_xy
    ax, ay = 0.6 * width_px, max(1.5, 0.09 * width_px)
    x0, x1 = int(max(0, fx - 2 * ax)), int(min(w, fx + 2 * ax + 1))
    y0, y1 = int(max(0, fy - 3 * ay)), int(min(h, fy + 3 * ay + 1))
    if x1 <= x0 or y1 <= y0:
        return factor
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    # Slightly behind the foot (upwards in the image) the ground is hidden by the object anyway.
    r2 = ((xx - fx) / ax) ** 2 + ((yy - (fy - 0.3 * ay)) / ay) ** 2
    shade = strength * np.exp(-1.5 * r2)
    factor[y0:y1, x0:x1] = 1.0 - cv2.GaussianBlur(shade, (0, 0), max(0.8, 0.15 * ay))
    return factor


def paste_obstacle(
    image: np.ndarray,
    rail_mask: np.ndarray,
    *,
    midpoint_xy: tuple[float, float],
    rail_distance_px: float,
    obstacle: Obstacle,
    rng: np.random.Generator,
    frame_size: tuple[int, int] | None = None,
    frame_offset: tuple[float, float] = (0.0, 0.0),
    frame_scale: float = 1.0,
    config: PasteConfig | None = None,
    base_label: np.ndarray | None = None,
) -> Pasted:
    """Paste one obstacle standing on the track at a midpoint (seed §1.4 steps 4–15).

    The object's width is width_m · d / 1.5 px (d / 1.5 px per metre, the gauge taken as 1.5 m),
    times U[1/1.3, 1.3); its bottom edge sits on the midpoint's row, shifted sideways by up to half
    its width. It is then gamma-jittered, brightness-matched half-way to the background, zoom
    blurred about the frame centre, depth blurred when far, noised and composited with soft edges.

    Args:
        image: (H, W, 3) uint8, a frame or a crop of one.
        rail_mask: (H, W) {0, 1} rail mask of `image`.
        midpoint_xy: (x, y) image px of the track midpoint the object stands on.
        rail_distance_px: d at that midpoint, image px.
        obstacle: the cut-out (RGBA + physical width in metres).
        rng: the one generator of the caller; every random choice is drawn from it.
        frame_size: (W, H) of the full frame; None means `image` is the frame.
        frame_offset: frame px of `image`'s top-left corner.
        frame_scale: frame px per image px (a 2d-side crop resized to 224 has 2d / 224).
        config: PasteConfig (defaults follow the seed).
        base_label: (H, W) 0/1/2 labels to extend (for several obstacles); default `rail_mask`.

    Returns:
        Pasted; the object is clipped to the image, which never fails.

    Raises:
        ValueError: bad shapes, d <= 0, or a fully transparent cut-out.
    """
    import cv2

    config = config or PasteConfig()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    height, width = image.shape[:2]
    if np.asarray(rail_mask).shape != (height, width):
        raise ValueError(f"rail mask {np.asarray(rail_mask).shape} != image {(height, width)}")
    if not rail_distance_px > 0:
        raise ValueError(f"rail distance must be > 0 px, got {rail_distance_px}")
    if frame_scale <= 0:
        raise ValueError(f"frame_scale must be > 0, got {frame_scale}")
    if frame_size is None:
        frame_w, frame_h = width * frame_scale, height * frame_scale
    else:
        frame_w, frame_h = float(frame_size[0]), float(frame_size[1])
    ox, oy = float(frame_offset[0]), float(frame_offset[1])
    mx, my = float(midpoint_xy[0]), float(midpoint_xy[1])

    # Step 4/5: target size from physics; the cut-out is first cut to its alpha bbox + margin.
    rgba = np.asarray(obstacle.rgba)
    bl, bt, br, bb = _alpha_bbox(rgba[..., 3])
    margin = 5
    cl, ct = max(bl - margin, 0), max(bt - margin, 0)
    cr, cb = min(br + margin, rgba.shape[1]), min(bb + margin, rgba.shape[0])
    rgba = rgba[ct:cb, cl:cr]
    bbox_w, bbox_h = br - bl, bb - bt
    reference = obstacle.width_m * rail_distance_px / config.gauge_m
    low = max(1, int(reference / config.width_jitter))
    high = max(low + 1, int(reference * config.width_jitter))
    target_w = int(rng.integers(low, high))
    scale = target_w / bbox_w
    target_h = max(1, round(bbox_h * scale))
    out_w = max(1, round(rgba.shape[1] * scale))
    out_h = max(1, round(rgba.shape[0] * scale))
    premult, alpha = _resize_rgba(rgba, (out_w, out_h))
    if config.soft_edges:
        alpha = _soft_edges(alpha)
    colour = premult / np.maximum(alpha, 1e-3)[..., None]

    # Step 8: gamma.
    gamma = float(rng.uniform(*config.gamma_range))
    colour = 255.0 * np.power(np.clip(colour, 0, 255) / 255.0, 1.0 / gamma)

    # Step 6: placement of the bbox; the bottom edge on the midpoint row.
    half = int(target_w / 2)
    x_shift = int(rng.integers(-half, half)) if config.x_offset and half > 0 else 0
    left = int(mx - target_w / 2 + x_shift)
    top = int(my - target_h)
    # Where the resized canvas (with its margin) goes in image px.
    place_x = left - round((bl - cl) * scale)
    place_y = top - round((bt - ct) * scale)

    # Step 9: brightness matching against the background under the object.
    solid = alpha > 0.5
    x0, y0 = max(place_x, 0), max(place_y, 0)
    x1, y1 = min(place_x + out_w, width), min(place_y + out_h, height)
    if x1 > x0 and y1 > y0 and solid.any():
        under = solid[y0 - place_y : y1 - place_y, x0 - place_x : x1 - place_x]
        if under.any():
            bg_mean = float(image[y0:y1, x0:x1][under].astype(np.float32).mean())
            obj_mean = float(colour[solid].mean())
            colour = colour + config.brightness_match * (bg_mean - obj_mean)
    colour = np.clip(colour, 0.0, 255.0)
    stack = np.dstack([colour * alpha[..., None], alpha]).astype(np.float32)

    # Step 10: zoom motion blur about the frame centre; the canvas grows by the largest smear.
    top_frame = oy + top * frame_scale
    steps = motion_steps(top_frame, int(round(frame_h)), config.max_motion_steps)
    steps = steps if config.motion_blur else 1
    centre = ((frame_w / 2.0 - ox) / frame_scale, (frame_h / 2.0 - oy) / frame_scale)
    zoom_max = (frame_h + 2.0 * (steps - 1)) / frame_h
    corners = np.array(
        [
            [place_x, place_y],
            [place_x + out_w, place_y],
            [place_x, place_y + out_h],
            [place_x + out_w, place_y + out_h],
        ],
        dtype=np.float64,
    )
    reach = float(np.max(np.hypot(*(corners - np.asarray(centre)).T)))
    pad = int(np.ceil(reach * (zoom_max - 1.0))) + 4
    stack = cv2.copyMakeBorder(stack, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    place_x, place_y = place_x - pad, place_y - pad
    stack = _zoom_blur(stack, (centre[0] - place_x, centre[1] - place_y), steps, frame_h)

    # Step 11: depth blur, 3x3 *frame* px per channel, for far, off-left, small objects.
    bottom_frame = oy + (top + target_h) * frame_scale
    left_frame = ox + left * frame_scale
    far = (frame_h - bottom_frame) > frame_h / 2 and left_frame > frame_w / 4
    if config.depth_blur and far and target_w * frame_scale < frame_w / 2:
        k = max(1, int(round(3.0 / frame_scale)))
        k += 1 - k % 2
        if k > 1:
            stack = cv2.blur(stack, (k, k), borderType=cv2.BORDER_CONSTANT)
    if frame_scale < 1.0:
        # The crop was enlarged from coarser frame pixels: take the object through the same loss.
        small = (
            max(1, round(stack.shape[1] * frame_scale)),
            max(1, round(stack.shape[0] * frame_scale)),
        )
        stack = cv2.resize(
            cv2.resize(stack, small, interpolation=cv2.INTER_AREA),
            (stack.shape[1], stack.shape[0]),
            interpolation=cv2.INTER_LINEAR,
        )

    # Clip the canvas to the image (seed §12.6: no crash when the object sticks out).
    ch, cw = stack.shape[:2]
    x0, y0 = max(place_x, 0), max(place_y, 0)
    x1, y1 = min(place_x + cw, width), min(place_y + ch, height)
    out_image = image.astype(np.float32)
    label = np.array(rail_mask if base_label is None else base_label, dtype=np.uint8, copy=True)
    if base_label is None:
        label = (label > 0).astype(np.uint8)
    full_alpha = np.zeros((height, width), np.float32)
    foot = (left + target_w / 2.0, float(top + target_h))
    if x1 <= x0 or y1 <= y0:
        return Pasted(
            image.copy(), label, full_alpha, None, (target_w, target_h), foot, obstacle.category
        )
    part = stack[y0 - place_y : y1 - place_y, x0 - place_x : x1 - place_x]
    part_alpha = np.clip(part[..., 3], 0.0, 1.0)
    # Step 12: colour noise on the object only (it is multiplied by alpha when compositing).
    sigma = config.noise_sigma
    if config.match_noise:
        sigma = max(sigma, _noise_level(image[y0:y1, x0:x1]))
    noise = rng.normal(0.0, sigma, size=part[..., :3].shape).astype(np.float32)
    obj_premult = part[..., :3] + noise * part_alpha[..., None]

    if config.contact_shadow > 0:
        shade = _contact_shadow((height, width), foot, float(target_w), config.contact_shadow)
        out_image *= shade[..., None]
    # Step 15: composite (premultiplied).
    region = out_image[y0:y1, x0:x1]
    out_image[y0:y1, x0:x1] = obj_premult + (1.0 - part_alpha[..., None]) * region
    full_alpha[y0:y1, x0:x1] = part_alpha
    # Step 14: the label rule.
    label[full_alpha > config.label_alpha] = OBSTACLE_LABEL
    composite = np.clip(np.rint(out_image), 0, 255).astype(np.uint8)
    ys, xs = np.nonzero(full_alpha > config.label_alpha)
    box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1) if len(xs) else None
    return Pasted(composite, label, full_alpha, box, (target_w, target_h), foot, obstacle.category)


@dataclass(frozen=True)
class Candidate:
    """A place an obstacle may stand: a main-track midpoint (frame px) and its rail distance d."""

    x: float
    y: float
    rail_distance_px: float


def candidate_positions(
    pairs: Sequence[Any], frame_size: tuple[int, int], *, min_distance_px: float = 50.0
) -> list[Candidate]:
    """Seed §1.4 step 2: main-track midpoints with d ≥ 50 whose 2d x 2d square fits the frame."""
    from core.data.crops import is_main_track, pair_midpoints

    width, height = frame_size
    out: list[Candidate] = []
    for pair in pairs:
        mids = pair_midpoints(pair)
        if not is_main_track(mids.points, (width, height)):
            continue
        for (x, y), d in zip(mids.points, mids.distances, strict=True):
            if (
                d >= min_distance_px
                and abs(width / 2 - x) < width / 2 - d
                and abs(height / 2 - y) < height / 2 - d
            ):
                out.append(Candidate(float(x), float(y), float(d)))
    return out


@dataclass(frozen=True)
class FishyFrame:
    """A frame with n pasted obstacles: image, 0/1/2 label and per-obstacle results."""

    image: np.ndarray
    label: np.ndarray
    pasted: tuple[Pasted, ...]


def fishy_frame(
    image: np.ndarray,
    rail_mask: np.ndarray,
    pairs: Sequence[Any],
    bank: ObstacleBank,
    rng: np.random.Generator,
    *,
    n_obstacles: int = 1,
    config: PasteConfig | None = None,
) -> FishyFrame | None:
    """Paste `n_obstacles` (default one, as the seed) obstacles on a full frame's main track.

    Positions are drawn from `candidate_positions`; obstacles are pasted far to near so that nearer
    ones occlude farther ones.

    Returns:
        FishyFrame, or None when the frame has no candidate position (seed: frame skipped).
    """
    if n_obstacles < 1:
        raise ValueError(f"n_obstacles must be >= 1, got {n_obstacles}")
    height, width = image.shape[:2]
    candidates = candidate_positions(pairs, (width, height))
    if not candidates:
        return None
    picks = rng.choice(len(candidates), size=min(n_obstacles, len(candidates)), replace=False)
    chosen = sorted((candidates[int(i)] for i in picks), key=lambda c: c.y)
    current, label = image, None
    results: list[Pasted] = []
    for cand in chosen:
        pasted = paste_obstacle(
            current,
            rail_mask,
            midpoint_xy=(cand.x, cand.y),
            rail_distance_px=cand.rail_distance_px,
            obstacle=bank.sample(rng),
            rng=rng,
            config=config,
            base_label=label,
        )
        current, label = pasted.image, pasted.label
        results.append(pasted)
    return FishyFrame(current, label, tuple(results))
