"""Propose a rail mask for a frame that has none (seed spec §9, with our own network).

The local detector only looks inside a rail mask. When the user gives none, the rail-mask
network (``railmask_unet``) segments every track in the frame. ``fill_gaps=True`` closes small
gaps and fills holes in the thresholded mask, because an obstacle on the track that the network
does not call "rail" must still be looked at; that is the mask `core.detect.pipeline` detects in
(P(rail) >= 0.5, gaps filled). The seed's proposer is *generous* as well (rail wherever
P(rail) >= 0.1); ``generous=True`` is that mode with the gaps filled. It spills past the track,
and the detector flags the spill (docs/BENCHMARKS.md, "The proposed mask the detector looks in").
"""

from __future__ import annotations

import functools
import os

import numpy as np

GENEROUS_THRESHOLD = 0.1  # the seed's P(background) <= 0.9 (§9)


@functools.lru_cache(maxsize=4)
def load_proposer(weights: str):
    """The ``railmask_unet`` of a shipped name or ``.safetensors`` path, loaded once per process.

    For proposing only: its BatchNorm is folded (`core.models.fold`); fine-tuning loads the
    weights with `core.io.weights.load_weights`.

    Raises:
        WeightsError: no such weights, or a bad file or card.
    """
    from core.io.weights import load_weights
    from core.models.fold import fold_batchnorm

    return fold_batchnorm(load_weights(weights).model)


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
    probability: np.ndarray,
    threshold: float = 0.5,
    *,
    fill_gaps: bool = False,
    generous: bool = False,
) -> np.ndarray:
    """Threshold P(rail) at `threshold`; optionally close gaps and fill holes.

    Args:
        probability: (H, W) P(rail) in [0, 1].
        threshold: P(rail) at or above which a pixel is rail, in (0, 1).
        fill_gaps: close gaps of about 1 % of the frame's long side and fill enclosed holes.
        generous: the seed's mode: threshold min(`threshold`, 0.1), and `fill_gaps`.

    Returns:
        (H, W) uint8 {0, 1}.
    """
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    if generous:
        threshold = min(threshold, GENEROUS_THRESHOLD)
    mask = (probability >= threshold).astype(np.uint8)
    if (generous or fill_gaps) and mask.any():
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
    fill_gaps: bool = False,
    generous: bool = False,
) -> np.ndarray:
    """Rail mask of every track in a frame (seed convention: rail heads and the area between).

    Args:
        image: (H, W, 3) uint8 RGB, any size; the network runs at long side
            ``model.config.inference_size`` (``working_size`` when 0) and the result is
            resized back.
        weights: shipped name or ``.safetensors`` path of a ``railmask_unet``.
        threshold: P(rail) at or above which a pixel is rail.
        fill_gaps: close small gaps and fill holes (`mask_from_probability`), so that an
            obstacle the track encloses stays inside the mask.
        generous: the seed's proposer mode (P(rail) >= 0.1), gaps filled.

    Returns:
        (H, W) uint8 {0, 1}.
    """
    return mask_from_probability(
        rail_probability(image, weights), threshold, fill_gaps=fill_gaps, generous=generous
    )
