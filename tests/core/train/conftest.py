"""Tiny synthetic training material with visible answers (no world renderer needed)."""

import numpy as np
import pytest

from core.train.data import FramePool, PatchPools


def _striped_pools(n: int = 6, size: int = 64, seed: int = 0) -> PatchPools:
    """Rail crops = vertical stripes inside a central band (the mask); negatives = noise."""
    rng = np.random.default_rng(seed)
    images = np.full((n, size, size, 3), 90, np.uint8)
    images[:, :, ::4] = 200  # "sleepers and rails": a regular pattern
    masks = np.zeros((n, size, size), np.uint8)
    masks[:, :, size // 4 : 3 * size // 4] = 1
    negatives = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
    return PatchPools(images=images, masks=masks, negatives=negatives, description={"fake": True})


def _frame_pool(n: int = 4, shape: tuple[int, int] = (36, 64)) -> FramePool:
    h, w = shape
    images = np.full((n, h, w, 3), 60, np.uint8)
    masks = np.zeros((n, h, w), np.uint8)
    masks[:, h // 2 :, w // 3 : 2 * w // 3] = 1
    images[masks.astype(bool)] = 180
    negatives = np.random.default_rng(0).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    return FramePool(images=images, masks=masks, negatives=negatives, description={"fake": True})


@pytest.fixture
def striped_pools():
    return _striped_pools


@pytest.fixture
def frame_pool():
    return _frame_pool
