import json

import pytest
import torch

from core.io import weights
from core.io.weights import (
    WeightsError,
    list_weights,
    load_card,
    load_weights,
    resolve_weights,
    save_weights,
    sha256_file,
)
from core.models import create_model

torch.set_num_threads(1)


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(0)
    model = create_model("patchclass_k13")
    card = {"metrics": {"fishy_val": {"auroc": 0.5}}, "localise": {"density_kernel": 11}}
    return save_weights(model, card, tmp_path / "tiny.safetensors"), model


def test_card_is_written_beside_with_hash_and_metadata(saved):
    path, model = saved
    card = json.loads(path.with_suffix(".json").read_text())
    assert card["name"] == "tiny" and card["model"] == "patchclass_k13"
    assert card["sha256"] == sha256_file(path)
    assert card["num_params"] == 56_418 and card["receptive_field"] == 13
    assert card["metrics"]["fishy_val"]["auroc"] == 0.5
    assert load_card(path) == card


def test_load_rebuilds_an_equal_model_in_eval_mode(saved):
    path, model = saved
    loaded = load_weights(path)
    assert not loaded.model.training and loaded.path == path
    for key, value in model.state_dict().items():
        assert torch.equal(value, loaded.model.state_dict()[key])


def test_corrupt_bytes_are_refused(saved):
    path, _ = saved
    data = bytearray(path.read_bytes())
    path.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(WeightsError):
        load_weights(path)


def test_pickle_file_is_refused_without_unpickling(tmp_path):
    model = create_model("patchclass_k13")
    path = tmp_path / "evil.safetensors"
    torch.save(model.state_dict(), path)
    with pytest.raises(WeightsError, match="pickled"):
        load_weights(path)


def test_non_safetensors_suffix_is_refused(tmp_path):
    path = tmp_path / "model.pth"
    path.write_bytes(b"\x80\x04")
    with pytest.raises(WeightsError, match="safetensors"):
        load_weights(path)


def test_sha_mismatch_is_refused(saved):
    path, _ = saved
    card_file = path.with_suffix(".json")
    card = json.loads(card_file.read_text())
    card["sha256"] = "0" * 64
    card_file.write_text(json.dumps(card))
    with pytest.raises(WeightsError, match="sha256"):
        load_weights(path)
    assert load_weights(path, verify=False).card["sha256"] == "0" * 64


def test_missing_card_is_reported(saved):
    path, _ = saved
    path.with_suffix(".json").unlink()
    with pytest.raises(FileNotFoundError, match="card"):
        load_weights(path)


def test_wrong_keys_or_shapes_are_named(saved, tmp_path):
    path, _ = saved
    card = json.loads(path.with_suffix(".json").read_text())
    # A k13 file under a card that claims k21: shapes and keys differ.
    card["model"], card["model_config"] = "patchclass_k21", {"stages": 1, "in_channels": 3}
    path.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(WeightsError, match="do not match the model"):
        load_weights(path)


def test_unknown_shipped_name_lists_the_shipped(monkeypatch, tmp_path, saved):
    path, _ = saved
    monkeypatch.setattr(weights, "WEIGHTS_DIR", path.parent)
    assert list_weights() == ["tiny"]
    assert resolve_weights("tiny") == path
    assert load_weights("tiny").card["name"] == "tiny"
    with pytest.raises(FileNotFoundError, match="known: tiny"):
        resolve_weights("nope")


def test_user_weights_are_listed_and_found_after_the_shipped(monkeypatch, tmp_path, saved):
    path, _ = saved
    shipped, user = tmp_path / "shipped", tmp_path / "user"
    shipped.mkdir()
    user.mkdir()
    for folder, name in ((shipped, "tiny"), (user, "tiny"), (user, "my_line")):
        for suffix in (".safetensors", ".json"):
            (folder / f"{name}{suffix}").write_bytes(path.with_suffix(suffix).read_bytes())
    monkeypatch.setattr(weights, "WEIGHTS_DIR", shipped)
    monkeypatch.setenv("RAILSIGHT_USER_WEIGHTS", str(user))
    # The user's "tiny" is shadowed by the shipped one: the name loads the shipped file.
    assert list_weights() == ["tiny", "my_line"]
    assert list_weights(include_user=False) == ["tiny"]
    assert resolve_weights("tiny") == shipped / "tiny.safetensors"
    assert resolve_weights("my_line") == user / "my_line.safetensors"
    assert weights.is_shipped("tiny") and not weights.is_shipped("my_line")


def test_float16_storage_halves_the_file_and_loads_into_float32(tmp_path):
    import torch

    from core.io.weights import load_weights, round_to_float16, save_weights
    from core.models import create_model

    torch.manual_seed(0)
    model = create_model("autoencoder", width=8).eval()
    round_to_float16(model)
    full = save_weights(model, {}, tmp_path / "full.safetensors")
    half = save_weights(model, {}, tmp_path / "half.safetensors", storage="float16")
    assert half.stat().st_size < 0.55 * full.stat().st_size
    loaded = load_weights(half)
    assert loaded.card["storage_dtype"] == "float16"
    for (name, a), b in zip(
        model.state_dict().items(), loaded.model.state_dict().values(), strict=True
    ):
        assert b.dtype == a.dtype and torch.equal(a, b), name  # rounded first: nothing lost


def test_the_default_detector_is_a_shipped_local_net_every_entry_point_uses():
    import argparse
    import inspect

    from core.adapt import AdaptSettings
    from core.cli.score import add_weights_arguments
    from core.detect.pipeline import LocalDetector, detect, load_detector

    card = load_card(weights.DEFAULT_DETECTOR)
    assert weights.is_shipped(weights.DEFAULT_DETECTOR)
    assert card["model"].startswith("patchclass_k")  # a local net: adapt and Teach start from it
    parser = argparse.ArgumentParser()
    add_weights_arguments(parser)
    assert parser.parse_args([]).weights == weights.DEFAULT_DETECTOR
    assert AdaptSettings(out="x.safetensors").base == weights.DEFAULT_DETECTOR
    for function, argument in (
        (LocalDetector.from_weights, "name_or_path"),
        (load_detector.__wrapped__, "weights"),
        (detect, "weights"),
    ):
        assert inspect.signature(function).parameters[argument].default == weights.DEFAULT_DETECTOR
