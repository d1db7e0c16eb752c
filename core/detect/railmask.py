"""Propose a rail mask for a frame that has none (seed spec §9, with our own network).

The local detector only looks inside a rail mask. When the user gives none, the rail-mask
network (``railmask_unet``) segments every track in the frame. The seed's proposer is
deliberately *generous* (rail wherever P(rail) >= 0.1) so that an obstacle standing on the track
stays inside the mask; ``generous=True`` does the same and also closes small gaps and fills
holes, because an obstacle the network does not call "rail" must still be looked at.
"""

from __future__ import annotations

import functools
import os

import numpy as np

GENEROUS_THRESHOLD = 0.1  # the seed's P(background) <= 0.9 (§9)


@functools.lru_cache(maxsize=4)
def load_proposer(weights: str):
    """The ``railmask_unet`` of a shipped name or ``.safetensors`` path, loaded once per process.

    Raises:
        WeightsError: no such weights, or a bad file or card.
    """
    from core.io.weights import load_weights

    return load_weights(weights).model


def rail_probability(image: np.ndarray, weights: str | os.PathLike = "railmask") -> np.ndarray:
    """P(rail) per pixel from the rail-mask network.

    Args:
        image: (H, W, 3) uint8 RGB, any size.
        weights: shipped name or ``.safetensors`` path of a ``railmask_unet``.

    Returns:
        (H, W) float32 in [0, 1].

    Raises:
        ValueError: not an (H, W, 3) uint8 image.
    """
    import torch

    from core.models.preprocess import preprocess

    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3:
        raise ValueError("image must be an (H, W, 3) uint8 RGB array")
    model = load_proposer(os.fspath(weights))
    with torch.inference_mode():
        logits = model(preprocess(image), long_side=model.proposal_size)
        probability = torch.softmax(logits.float(), dim=1)[0, 1]
    return np.ascontiguousarray(probability.numpy(), dtype=np.float32)


def mask_from_probability(
    probability: np.ndarray, threshold: float = 0.5, *, generous: bool = False
) -> np.ndarray:
    """Threshold P(rail); with `generous`, use min(threshold, 0.1), close gaps and fill holes.

    Returns:
        (H, W) uint8 {0, 1}.
    """
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    if generous:
        threshold = min(threshold, GENEROUS_THRESHOLD)
    mask = (probability >= threshold).astype(np.uint8)
    if generous and mask.any():
        import cv2
        from scipy import ndimage

        # Closing radius ~1 % of the frame: bridges an obstacle's gap across a track without
        # merging neighbouring tracks.
        radius = max(1, round(0.01 * max(mask.shape)))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
        mask = ndimage.binary_fill_holes(mask).astype(np.uint8)
    return mask


def propose_rail_mask(
    image: np.ndarray,
    weights: str | os.PathLike = "railmask",
    threshold: float = 0.5,
    *,
    generous: bool = False,
) -> np.ndarray:
    """Rail mask of every track in a frame (seed convention: rail heads and the area between).

    Args:
        image: (H, W, 3) uint8 RGB, any size; the network runs at long side
            ``model.config.inference_size`` (``working_size`` when 0) and the result is
            resized back.
        weights: shipped name or ``.safetensors`` path of a ``railmask_unet``.
        threshold: P(rail) at or above which a pixel is rail.
        generous: the seed's proposer mode (P(rail) >= 0.1) plus gap closing and hole filling,
            so that obstacles on the track stay inside the mask.

    Returns:
        (H, W) uint8 {0, 1}.
    """
    return mask_from_probability(rail_probability(image, weights), threshold, generous=generous)
