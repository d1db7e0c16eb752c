"""Flat-patch probe: does a local detector see a plain, untextured square lying on the rails?

A local network should call anything that does not look like railway texture anomalous. Pasting
flat squares of known colours on the rails of obstacle-free crops and reading P("not railway")
inside them shows what the network has learned to ignore: one that separates railway from the rest
by colour rather than by structure scores a flat grey square as railway, and so misses a grey car,
a concrete block or a white shirt on grey ballast. ``python -m core probe`` runs it.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

# RGB colours of the probe squares, from white to black and a few saturated ones.
PROBE_COLOURS: dict[str, tuple[int, int, int]] = {
    "white": (230, 230, 230),
    "light_grey": (170, 170, 170),
    "grey": (120, 120, 120),
    "dark_grey": (70, 70, 70),
    "black": (20, 20, 20),
    "brown": (110, 80, 50),
    "skin": (210, 170, 140),
    "red": (180, 40, 40),
    "green": (60, 140, 60),
    "blue": (50, 70, 170),
}


def _square_origin(mask: np.ndarray, side: int, rng: np.random.Generator) -> tuple[int, int]:
    """Top-left of a side x side square centred on a random rail pixel, kept inside the image."""
    ys, xs = np.nonzero(mask)
    k = int(rng.integers(len(ys)))
    top = int(np.clip(ys[k] - side // 2, 0, mask.shape[0] - side))
    left = int(np.clip(xs[k] - side // 2, 0, mask.shape[1] - side))
    return top, left


def flat_patch_probe(
    detector: Any,
    samples: Iterable[Any],
    *,
    side: int = 40,
    n_images: int = 20,
    seed: int = 0,
    colours: dict[str, tuple[int, int, int]] | None = None,
) -> dict[str, Any]:
    """Mean P("not railway") inside flat squares pasted on the rails of obstacle-free crops.

    Per image, one square position (centred on a random rail pixel); every colour is pasted there
    in turn. The score is averaged over the square's inner part (a side / 5 margin is left out,
    where the network also sees the square's edge, which any detector may flag).

    Args:
        detector: anything with ``score_crops((B, H, W, 3) uint8) -> (B, H, W)`` in [0, 1].
        samples: folder-format samples; those with a rail mask and without an obstacle are used.
        side: square side in px (the crops are 224 px; a 40 px square is ~0.5 m there).
        n_images: how many crops to use (the first ones that qualify).
        seed: seed of the square positions.
        colours: name -> RGB (default `PROBE_COLOURS`).

    Returns:
        {"colours": {name: mean score}, "rail": mean score of the rail pixels of the unmodified
        crops (the level a square must exceed to stand out), "n_images", "side", "seed"}.

    Raises:
        ValueError: no usable crop, or a crop smaller than the square.
    """
    colours = PROBE_COLOURS if colours is None else colours
    rng = np.random.default_rng(seed)
    margin = side // 5
    inner = (slice(margin, side - margin), slice(margin, side - margin))
    totals = dict.fromkeys(colours, 0.0)
    rail_scores: list[float] = []
    used = 0
    for sample in samples:
        if used >= n_images:
            break
        mask = None if sample.rail_mask is None else np.asarray(sample.rail_mask) != 0
        if mask is None or sample.has_obstacle or not mask.any():
            continue
        image = np.asarray(sample.image)
        if min(image.shape[:2]) < side:
            raise ValueError(f"{sample.name}: {image.shape[1]}x{image.shape[0]} < {side} px square")
        top, left = _square_origin(mask, side, rng)
        batch = np.repeat(image[None], len(colours) + 1, axis=0)
        for j, rgb in enumerate(colours.values(), start=1):
            batch[j, top : top + side, left : left + side] = rgb
        maps = detector.score_crops(batch)
        rail_scores.append(float(maps[0][mask].mean()))
        for j, name in enumerate(colours, start=1):
            window = maps[j, top : top + side, left : left + side]
            totals[name] += float(window[inner].mean())
        used += 1
    if not used:
        raise ValueError("no obstacle-free crop with a rail mask to probe")
    return {
        "colours": {name: round(total / used, 4) for name, total in totals.items()},
        "rail": round(float(np.mean(rail_scores)), 4),
        "n_images": used,
        "side": side,
        "seed": seed,
    }
