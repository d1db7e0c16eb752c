import numpy as np
import pytest
import torch

from core.detect.railmask import mask_from_probability
from core.io.weights import save_weights
from core.models import create_model
from core.models.railmask import RailMaskConfig

torch.set_num_threads(1)


def test_small_enough_to_ship(tmp_path):
    model = create_model("railmask_unet")
    path = save_weights(model, {}, tmp_path / "railmask.safetensors")
    assert path.stat().st_size < 2_000_000


def test_any_frame_size_comes_back_at_that_size():
    model = create_model("railmask_unet", working_size=96).eval()
    with torch.no_grad():
        for size in [(54, 96), (100, 37), (200, 300)]:
            assert model(torch.randn(1, 3, *size)).shape == (1, 2, *size)


def test_receptive_field_spans_the_whole_frame():
    # The global-pooling branch makes a corner pixel depend on the opposite corner.
    model = create_model("railmask_unet", working_size=128).eval()
    x = torch.randn(1, 3, 72, 128, requires_grad=True)
    model(x)[0, 1, 0, 0].backward()
    assert x.grad[0, :, -4:, -4:].abs().sum() > 0


def test_working_shape_keeps_the_aspect():
    model = create_model("railmask_unet", working_size=320)
    assert model.working_shape(1080, 1920) == (180, 320)
    assert model.working_shape(1920, 1080) == (320, 180)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="working_size"):
        RailMaskConfig(working_size=10)


def test_mask_from_probability_plain_and_generous():
    probability = np.zeros((40, 40), np.float32)
    probability[10:30, 10:30] = 0.8
    probability[18:22, 18:22] = 0.05  # an "obstacle" the network does not call rail
    probability[0:3, 0:3] = 0.2
    plain = mask_from_probability(probability, 0.5)
    assert plain.dtype == np.uint8 and plain.sum() == 400 - 16
    generous = mask_from_probability(probability, 0.5, generous=True)
    assert generous[18:22, 18:22].all()  # hole filled
    assert generous[0:3, 0:3].all()  # P(rail) = 0.2 >= 0.1
    with pytest.raises(ValueError, match="threshold"):
        mask_from_probability(probability, 1.5)
