import numpy as np
import pytest
import torch

from core.detect.railmask import load_proposer, mask_from_probability, rail_probability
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


def test_working_image_is_padded_below_as_in_training():
    # Training frames are 16:9: at working size 320 they are 180 rows, padded by 12 to 192.
    model = create_model("railmask_unet", working_size=320).eval()
    assert model.bottom_pad_rows == 12
    seen = []
    model.down[0].register_forward_hook(lambda module, args, out: seen.append(args[0].shape[-2:]))
    with torch.no_grad():
        for height, width, padded in [
            (180, 320, (192, 320)),  # a training frame: its own 12 rows
            (320, 320, (352, 320)),  # square: 320 is a multiple of 32, so 32 rows more
            (256, 320, (288, 320)),  # 5:4
            (240, 320, (256, 320)),  # 4:3: 16 rows are enough
        ]:
            seen.clear()
            assert model(torch.randn(1, 3, height, width)).shape == (1, 2, height, width)
            assert tuple(seen[0]) == padded


def test_frames_are_proposed_at_the_inference_size(tmp_path):
    model = create_model("railmask_unet", working_size=96, inference_size=128).eval()
    path = save_weights(model, {}, tmp_path / "rm.safetensors")
    seen = []
    loaded = load_proposer(str(path))  # the cached model rail_probability uses
    hook = loaded.down[0].register_forward_hook(lambda m, args, out: seen.append(args[0].shape))
    try:
        probability = rail_probability(np.zeros((108, 192, 3), np.uint8), path)
        with torch.no_grad():
            loaded(torch.zeros(1, 3, 108, 192))  # training-time call: working_size
    finally:
        hook.remove()
    assert probability.shape == (108, 192)
    # 128 x 72 padded to 96 rows (at least the 10 rows of a 96 x 54 training frame), then 96 x 54
    # padded by its own 10 rows to 64.
    assert [tuple(shape[-2:]) for shape in seen] == [(96, 128), (64, 96)]


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="working_size"):
        RailMaskConfig(working_size=10)
    with pytest.raises(ValueError, match="inference_size"):
        RailMaskConfig(inference_size=32)
    assert RailMaskConfig(inference_size=0).inference_size == 0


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
    filled = mask_from_probability(probability, 0.5, fill_gaps=True)
    assert filled[18:22, 18:22].all() and not filled[0:3, 0:3].any()  # threshold kept at 0.5
    assert filled.sum() == 400
    with pytest.raises(ValueError, match="threshold"):
        mask_from_probability(probability, 1.5)
