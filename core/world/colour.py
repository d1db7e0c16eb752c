"""Colour transforms for colour constancy: white balance, hue rotation, greyscale.

Real cameras disagree on colour far more than the embedded world's sensors do: white balance drifts
green, blue or amber, saturation differs, some footage is near grey. A network trained on the
world's palette reads such a cast as "not railway". These functions let training (and the
robustness battery) move an image's colours while keeping its structure.

Images are (H, W, 3) RGB, float32 (any scale, e.g. 0..255 or 0..1; the transforms are linear in
the input or act on the chroma plane) or uint8 (converted, clipped and rounded back).
"""

from __future__ import annotations

import math

import numpy as np

# ITU-R BT.601 luma weights (what cv2's RGB2GRAY uses).
LUMA = np.array([0.299, 0.587, 0.114], np.float32)
# RGB -> YIQ; the rows are luma, then the two chroma axes (orange-blue, purple-green).
_RGB_TO_YIQ = np.array(
    [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], np.float32
)
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ).astype(np.float32)


def _check(image: np.ndarray) -> tuple[np.ndarray, bool]:
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {image.shape}")
    if image.dtype == np.uint8:
        return image.astype(np.float32), True
    if image.dtype not in (np.float32, np.float64):
        raise ValueError(f"image must be uint8 or float, got {image.dtype}")
    return image.astype(np.float32, copy=False), False


def _back(image: np.ndarray, was_uint8: bool) -> np.ndarray:
    if was_uint8:
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return image.astype(np.float32, copy=False)


def white_balance_gains(temperature: float, tint: float) -> np.ndarray:
    """Per-channel gains (3,) of a colour cast at constant luminance.

    Args:
        temperature: log gain; > 0 warms (R up, B down), < 0 cools (blue light, snow-blue).
        tint: log gain of G; > 0 greens, < 0 turns magenta.

    Returns:
        (3,) float32 gains g with LUMA · g = 1, so a grey surface keeps its brightness.
    """
    gains = np.exp(np.array([temperature, tint, -temperature], np.float32))
    return gains / float(LUMA @ gains)


def random_white_balance_gains(rng: np.random.Generator, strength: float) -> np.ndarray:
    """Gains of one random cast: temperature and tint uniform in ±strength, 10 % channel jitter.

    Args:
        rng: the random stream (three draws plus one of 3 normals).
        strength: max |log gain| of temperature and tint (0.25 ≈ ±28 %).

    Returns:
        (3,) float32 gains at constant luminance (see `white_balance_gains`).
    """
    temperature = rng.uniform(-strength, strength)
    tint = rng.uniform(-strength, strength)
    jitter = np.exp(rng.normal(0.0, 0.1 * strength, 3)).astype(np.float32)
    gains = white_balance_gains(temperature, tint) * jitter
    return gains / float(LUMA @ gains)


def apply_gains(image: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Multiply each channel by its gain (a white-balance cast); same dtype out."""
    work, was_uint8 = _check(image)
    return _back(work * np.asarray(gains, np.float32), was_uint8)


def hue_rotate(image: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate hue by `degrees` in the YIQ chroma plane; luma (Y) and chroma magnitude are kept.

    Greys stay grey, so a grey rail or ballast is unchanged while green grass may turn blue.
    """
    work, was_uint8 = _check(image)
    angle = math.radians(degrees)
    rotation = np.array(
        [
            [1.0, 0.0, 0.0],
            [0.0, math.cos(angle), -math.sin(angle)],
            [0.0, math.sin(angle), math.cos(angle)],
        ],
        np.float32,
    )
    matrix = _YIQ_TO_RGB @ rotation @ _RGB_TO_YIQ  # RGB -> YIQ -> rotated -> RGB, in one 3x3
    return _back(work @ matrix.T, was_uint8)


def greyscale(image: np.ndarray) -> np.ndarray:
    """Luma (BT.601) in all three channels; same dtype out."""
    work, was_uint8 = _check(image)
    grey = work @ LUMA
    return _back(np.repeat(grey[..., None], 3, axis=2), was_uint8)
