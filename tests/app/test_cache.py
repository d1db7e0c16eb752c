"""ui.cache outside a page: shared models, and fresh ones when the weights file changes."""

from __future__ import annotations

import torch
from stubs import write_global_weights, write_stub_weights

from ui import cache


def test_detector_is_shared_until_the_weights_change(app_env, monkeypatch, tmp_path):
    import core.io.weights

    monkeypatch.setattr(core.io.weights, "WEIGHTS_DIR", write_stub_weights(tmp_path / "w"))
    first = cache.detector("local_rf21")
    assert cache.detector("local_rf21") is first  # one object per process, for every session
    torch.manual_seed(123)  # retrain (here: re-initialise) and ship under the same name
    from core.io.weights import save_weights
    from core.models import create_model

    save_weights(
        create_model("patchclass_k21"),
        {"model": "patchclass_k21"},
        tmp_path / "w" / "local_rf21.safetensors",
    )
    cache.weight_card.clear()  # what the card cache's 60 s ttl does on its own
    second = cache.detector("local_rf21")
    assert second is not first
    assert second.card["sha256"] != first.card["sha256"]


def test_score_is_cached_per_weights_version(app_env):
    import numpy as np

    image = np.full((32, 32, 3), 120, np.uint8)
    mask = np.ones((32, 32), np.uint8)
    first = cache.score("local_rf21", image, mask)
    again = cache.score("local_rf21", image, mask)
    assert first.anomaly_map.shape == (32, 32)
    assert np.array_equal(first.anomaly_map, again.anomaly_map)
    other = cache.score("local_rf13", image, mask)
    assert not np.array_equal(first.anomaly_map, other.anomaly_map)


def test_the_sidebar_offers_patchdiffs_but_teach_keeps_the_local_detectors(app_env):
    from core.io.weights import user_weights_dir

    write_global_weights(user_weights_dir())
    cache.forget_weight_lists()
    assert "patchdiff_test" in cache.detector_weight_names()
    assert "patchdiff_test" not in cache.local_weight_names()
    assert "ae_test" not in cache.detector_weight_names()  # an auto-encoder is not a detector
    assert set(cache.local_weight_names()) <= set(cache.detector_weight_names())


def test_the_sidebar_offers_the_error_baselines_of_installed_autoencoders(app_env, monkeypatch):
    from core.detect import reconstruction
    from core.io.weights import user_weights_dir

    write_global_weights(user_weights_dir(), patchdiff=False)
    monkeypatch.setitem(reconstruction.ERROR_DETECTORS, "ae_test_error", ("ae_test", "abs"))
    cache.forget_weight_lists()
    names = cache.detector_weight_names()
    assert "ae_test_error" in names and names[-1] == "ae_test_error"  # after the local ones
    assert "ae_mse_error" not in names  # its auto-encoder, ae_mse, is not installed here
    card = cache.weight_card("ae_test_error")
    assert card["autoencoder"] == "ae_test" and "description" in card


def test_a_global_detector_shares_the_pages_autoencoder(app_env):
    from core.io.weights import user_weights_dir

    write_global_weights(user_weights_dir())
    cache.weight_card.clear()
    detector = cache.detector("patchdiff_test")
    assert detector.autoencoder is cache.autoencoder("ae_test")  # one copy per process
    assert cache.weights_version("patchdiff_test").endswith(cache.weights_version("ae_test"))


def test_the_pages_propose_the_mask_detect_looks_in(app_env, monkeypatch):
    # Detect and Label show the proposal for correction; it must be the mask `core detect`
    # would use: P(rail) >= 0.5 with the track's holes filled, the uncertain fringe left out.
    import numpy as np

    from core.detect import railmask

    probability = np.zeros((64, 64), np.float32)
    probability[:, 20:40] = 0.8
    probability[30:36, 26:34] = 0.05  # an obstacle the network does not call rail
    probability[:, 40:44] = 0.2
    monkeypatch.setattr(railmask, "rail_probability", lambda image, weights="railmask": probability)
    mask = cache.propose_mask(np.zeros((64, 64, 3), np.uint8))
    expected = np.zeros((64, 64), np.uint8)
    expected[:, 20:40] = 1
    np.testing.assert_array_equal(mask, expected)


def test_detector_proposer_follows_the_card_and_falls_back_to_the_shipped_one(app_env, monkeypatch):
    cards = {"adapted": {"proposer": "adapted_railmask"}, "plain": {"model": "patchclass_k21"}}

    def weight_card(name):
        if name not in cards:
            raise FileNotFoundError(name)
        return cards[name]

    monkeypatch.setattr(cache, "weight_card", weight_card)
    assert cache.detector_proposer("adapted") == "adapted_railmask"
    assert cache.detector_proposer("plain") == "railmask"
    assert cache.detector_proposer("gone") == "railmask"  # the page reports the missing weights
    assert cache.detector_proposer(None) == "railmask"  # Label: no detector on the page


def test_propose_mask_asks_the_given_proposer(app_env, monkeypatch):
    import numpy as np

    from core.detect import railmask

    asked = []

    def probability(image, weights="railmask"):
        asked.append(weights)
        return np.ones(image.shape[:2], np.float32)

    monkeypatch.setattr(railmask, "rail_probability", probability)
    image = np.zeros((32, 32, 3), np.uint8)
    cache.propose_mask(image, "adapted_railmask")
    cache.propose_mask(image)
    assert asked == ["adapted_railmask", "railmask"]  # cached apart: the proposer is in the key
