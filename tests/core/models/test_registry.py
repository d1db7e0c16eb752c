import pytest
import torch

from core.io.weights import load_weights, save_weights
from core.models import create_model, list_models
from core.models.registry import model_config

torch.set_num_threads(1)
ALL_MODELS = list_models()
# Per-pixel two-class networks (the global models have their own tests: test_autoencoder.py).
SEGMENTATION_MODELS = list_models("patchclass") + list_models("railmask")


def _input(name: str, side: int = 32) -> torch.Tensor:
    channels = 4 if name == "discriminator" else 3  # image + rail mask
    return torch.randn(2, channels, side, side)


def test_families_are_listed():
    assert list_models("patchclass") == [
        "patchclass_k13",
        "patchclass_k21",
        "patchclass_k29",
        "patchclass_k35",
        "patchclass_k51",
    ]
    assert "railmask_unet" in list_models("railmask")
    assert list_models("nonexistent") == []


def test_unknown_name_lists_valid_names():
    with pytest.raises(KeyError, match="patchclass_k21"):
        create_model("patchclass_k99")


def test_unknown_override_is_a_value_error():
    with pytest.raises(ValueError, match="bad override"):
        create_model("patchclass_k21", colour="red")


@pytest.mark.parametrize("name", SEGMENTATION_MODELS)
@pytest.mark.parametrize("size", [(32, 48), (34, 30)])
def test_forward_keeps_height_and_width(name, size):
    model = create_model(name).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, *size))
    assert out.shape == (2, 2, *size)


@pytest.mark.parametrize("name", ALL_MODELS)
def test_backward_gives_finite_gradients(name):
    torch.manual_seed(0)
    model = create_model(name).train()
    model(_input(name)).sum().backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


@pytest.mark.parametrize("name", ALL_MODELS)
def test_state_dict_round_trips_through_weights_files(name, tmp_path):
    torch.manual_seed(1)
    model = create_model(name).eval()
    x = _input(name)
    path = save_weights(model, {"metrics": {}}, tmp_path / f"{name}.safetensors")
    loaded = load_weights(path)
    assert loaded.card["model"] == name
    with torch.no_grad():
        assert torch.equal(model(x), loaded.model(x))
    rebuilt = create_model(loaded.card["model"], **loaded.card["model_config"])
    assert model_config(rebuilt) == model_config(model)
    assert rebuilt.state_dict().keys() == model.state_dict().keys()
