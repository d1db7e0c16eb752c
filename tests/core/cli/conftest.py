"""Fixtures shared by the CLI tests."""

import pytest
import torch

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
