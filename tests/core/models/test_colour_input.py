import math

import pytest
import torch

from core.models import create_model
from core.models.colour_input import (
    LOG_EPS,
    ChromaCentredConv2d,
    chroma_channels_of,
    log_chroma,
)
from core.models.patchclass import PatchClassConfig, PatchClassNet
from core.models.preprocess import IMAGENET_MEAN, IMAGENET_STD

torch.set_num_threads(1)


def normalised(rgb: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1], (B, 3, H, W) -> the ImageNet-normalised input the networks take."""
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (rgb - mean) / std


def test_log_chroma_of_known_pixels():
    grey = torch.full((1, 3, 2, 2), 0.5)
    out = log_chroma(normalised(grey))
    assert out.shape == (1, 3, 2, 2)
    assert torch.allclose(out[:, 1:], torch.zeros(1, 2, 2, 2), atol=1e-5)  # grey: u = v = 0
    assert torch.allclose(out[:, 0], torch.full((1, 2, 2), math.log(0.5 + LOG_EPS)), atol=1e-5)
    reddish = torch.tensor([0.6, 0.3, 0.15]).view(1, 3, 1, 1)
    u, v = log_chroma(normalised(reddish))[0, 1:, 0, 0]
    assert u.item() == pytest.approx(math.log(0.61 / 0.31), abs=1e-4)
    assert v.item() == pytest.approx(math.log(0.16 / 0.31), abs=1e-4)


def test_a_gain_shifts_the_chroma_channels_by_a_constant():
    torch.manual_seed(0)
    rgb = torch.rand(2, 3, 16, 16) * 0.5 + 0.25  # no clipping after the gains below
    gains = torch.tensor([0.8, 1.1, 0.9]).view(1, 3, 1, 1)
    shift = log_chroma(normalised(rgb * gains)) - log_chroma(normalised(rgb))
    expected_u, expected_v = math.log(0.8 / 1.1), math.log(0.9 / 1.1)
    # Exact up to the LOG_EPS floor: about LOG_EPS |1 - g| / (g I) per channel, I >= 0.25 here,
    # so <= 0.010 (R) + 0.004 (G) for u and 0.004 (B) + 0.004 (G) for v.
    assert (shift[:, 1] - expected_u).abs().max() < 0.015
    assert (shift[:, 2] - expected_v).abs().max() < 0.009


def test_stacked_images_are_mapped_alike():
    torch.manual_seed(1)
    a, b = normalised(torch.rand(1, 3, 8, 8)), normalised(torch.rand(1, 3, 8, 8))
    both = log_chroma(torch.cat([a, b], dim=1))
    assert torch.allclose(both[:, :3], log_chroma(a)) and torch.allclose(both[:, 3:], log_chroma(b))
    assert chroma_channels_of(6) == (1, 2, 4, 5)
    with pytest.raises(ValueError, match="3k"):
        log_chroma(torch.zeros(1, 4, 8, 8))


def test_centred_conv_ignores_offsets_on_chroma_channels_only():
    torch.manual_seed(2)
    conv = ChromaCentredConv2d(3, 8, kernel_size=3, padding=1, chroma_channels=(1, 2))
    window_mean = conv.centred_weight().mean(dim=(2, 3))
    assert torch.allclose(window_mean[:, 1:], torch.zeros(8, 2), atol=1e-7)
    assert torch.allclose(window_mean[:, 0], conv.weight.mean(dim=(2, 3))[:, 0])
    x = torch.randn(2, 3, 12, 12)
    offset = torch.tensor([0.0, 0.7, -0.4]).view(1, 3, 1, 1)
    with torch.no_grad():
        assert torch.allclose(conv(x + offset), conv(x), atol=1e-5)  # borders included
        luminance = torch.tensor([0.5, 0.0, 0.0]).view(1, 3, 1, 1)
        assert not torch.allclose(conv(x + luminance), conv(x), atol=1e-3)
    assert set(conv.state_dict()) == {"weight", "bias"}  # loads like an nn.Conv2d


def _trained_stats(model: PatchClassNet) -> PatchClassNet:
    """Give BatchNorm running statistics from a few random batches, then eval mode."""
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(normalised(torch.rand(8, 3, 32, 32) * 0.5 + 0.25))
    return model.eval()


def _cast_response(colour_input: str) -> float:
    """Largest change of an untrained map's P(not railway) under a cast, luminance input cut."""
    torch.manual_seed(3)
    model = PatchClassNet(PatchClassConfig(colour_input=colour_input))
    with torch.no_grad():
        model.block1[0][0].weight[:, 0] = 0.0  # log luminance (or R) cut: chroma (or G, B) only
    model = _trained_stats(model)
    rgb = torch.rand(2, 3, 32, 32) * 0.5 + 0.25
    gains = torch.tensor([1.15, 0.9, 0.8]).view(1, 3, 1, 1)
    with torch.no_grad():
        before = model(normalised(rgb)).softmax(1)[:, 0]
        after = model(normalised(rgb * gains)).softmax(1)[:, 0]
    return (after - before).abs().max().item()


def test_a_network_reading_chroma_only_does_not_see_a_cast():
    rgb, chroma = _cast_response("rgb"), _cast_response("log_chroma")
    # Same weights and statistics draw; the seed's RGB input moves, log chroma only by the
    # LOG_EPS residual.
    assert chroma < rgb / 10, (chroma, rgb)


def test_log_chroma_keeps_parameters_names_and_receptive_field():
    rgb = create_model("patchclass_k21")
    chroma = create_model("patchclass_k21", colour_input="log_chroma")
    assert chroma.state_dict().keys() == rgb.state_dict().keys()
    chroma.load_state_dict(rgb.state_dict())  # strict: same names and shapes
    assert sum(p.numel() for p in chroma.parameters()) == 93_378
    from core.models.receptive_field import measure_receptive_field_range

    measured = measure_receptive_field_range(chroma, size=72)
    assert (measured.largest, measured.smallest) == (21, 19)


def test_bad_colour_input_is_refused():
    with pytest.raises(ValueError, match="colour_input must be one of"):
        PatchClassConfig(colour_input="lab")
    with pytest.raises(ValueError, match="3k"):
        PatchClassConfig(colour_input="log_chroma", in_channels=4)


def test_weights_round_trip_keeps_the_colour_input(tmp_path):
    from core.io.weights import load_weights, save_weights

    model = create_model("patchclass_k21", colour_input="log_chroma")
    save_weights(model, {}, tmp_path / "chroma.safetensors")
    loaded = load_weights(tmp_path / "chroma.safetensors")
    assert loaded.card["model_config"]["colour_input"] == "log_chroma"
    assert isinstance(loaded.model.block1[0][0], ChromaCentredConv2d)
    x = normalised(torch.rand(1, 3, 24, 24))
    with torch.no_grad():
        assert torch.equal(loaded.model.eval()(x), model.eval()(x))
