"""Fixtures shared by the CLI tests."""

import numpy as np
import pytest
import torch

from core.data.folder import Sample, write_sample
from core.io.weights import save_weights
from core.models import create_model


@pytest.fixture(scope="module")
def fine_grid_weights(tmp_path_factory):
    """Untrained PatchClass21 weights whose card's default (7, 0.97) lies beyond the paper's
    θ grid (as local_rf21's does) and whose recipe grid is [7, 11] x [0.5, 0.97]."""
    torch.manual_seed(0)
    card = {
        "model": "patchclass_k21",
        "localise": {"density_kernel": 7, "threshold": 0.97},
        "resolved_config": {"eval": {"kernels": [7, 11], "thresholds": [0.5, 0.97]}},
    }
    model = create_model("patchclass_k21").eval()
    return save_weights(model, card, tmp_path_factory.mktemp("w") / "fine_grid.safetensors")


def _write_crop_set(root, n=4, seed=0, brightness=1.0, size=64):
    """`n` random-texture crops ``img0..`` on a rail band, the odd ones with a magenta obstacle."""
    rng = np.random.default_rng(seed)
    rail = np.zeros((size, size), np.uint8)
    rail[:, 16:48] = 1
    for i in range(n):
        image = rng.integers(40, 140, (size, size, 3), dtype=np.uint8)
        if brightness != 1.0:
            image = (image * brightness).astype(np.uint8)
        obstacle = None
        if i % 2:
            obstacle = np.zeros((size, size), np.uint8)
            obstacle[20:36, 22:40] = 1
            image[obstacle == 1] = (230, 30, 200)
        write_sample(root, Sample(f"img{i}", image, rail, obstacle, obstacle is not None, None))
    return root


@pytest.fixture(scope="session")
def write_crop_set():
    """`write_crop_set(root, n=4, seed=0, brightness=1.0) -> root`: a tiny folder-format set."""
    return _write_crop_set
