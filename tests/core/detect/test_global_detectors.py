"""Global detectors answer the local detector's calls; reconstructions are uint8 round trips."""

import numpy as np
import pytest
import torch

from core.detect import reconstruction as rec
from core.detect.pipeline import LocalDetector, detect
from core.detect.reconstruction import (
    PatchDiffDetector,
    ReconstructionErrorDetector,
    autoencoder_name,
    detector_card,
    detector_from_weights,
    error_map,
    flat_colour_l1,
    load_autoencoder,
    reconstruct_batch,
    reconstruction_l1,
)
from core.io.weights import WeightsError, save_weights, user_weights_dir
from core.models import create_model, preprocess


@pytest.fixture
def tiny_global(monkeypatch):
    """An untrained small auto-encoder and PatchDiff saved in the user weights dir."""
    torch.manual_seed(0)
    ae = create_model("autoencoder", width=4, code_channels=2).eval()
    diff = create_model("patchclass_k21", in_channels=6).eval()
    folder = user_weights_dir()
    folder.mkdir(parents=True, exist_ok=True)
    save_weights(
        ae,
        {
            "model": "autoencoder",
            "error_maps": {
                "abs": {
                    "localise": {"density_kernel": 9, "threshold": 0.3},
                    "metrics": {"auroc": 0.5},
                }
            },
        },
        folder / "ae_tiny.safetensors",
    )
    card = {
        "model": "patchclass_k21",
        "autoencoder": "ae_tiny",
        "localise": {"density_kernel": 7, "threshold": 0.6},
    }
    save_weights(diff, card, folder / "patchdiff_tiny.safetensors")
    monkeypatch.setitem(rec.ERROR_DETECTORS, "ae_tiny_error", ("ae_tiny", "abs"))
    return ae, diff


def _crop(seed: int = 0, shape=(64, 96)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    mask = np.zeros(shape, np.uint8)
    mask[:, shape[1] // 3 : 2 * shape[1] // 3] = 1
    return image, mask


def test_reconstruct_batch_is_the_quantised_tanh_output(tiny_global):
    ae, _ = tiny_global
    image, _ = _crop()
    out = reconstruct_batch(ae, image[None])
    with torch.no_grad():
        expected = ((ae(preprocess(image)) + 1) * 127.5).round().clamp(0, 255).byte()
    assert out.dtype == np.uint8 and out.shape == (1, 64, 96, 3)
    assert np.array_equal(out[0], expected[0].permute(1, 2, 0).numpy())


def test_reconstruct_batch_pads_odd_sizes_and_crops_back(tiny_global):
    ae, _ = tiny_global
    image, _ = _crop(shape=(70, 45))
    assert reconstruct_batch(ae, image[None]).shape == (1, 70, 45, 3)
    with pytest.raises(ValueError, match="uint8"):
        reconstruct_batch(ae, image[None].astype(np.float32))
    with pytest.raises(ValueError, match="training mode"):
        reconstruct_batch(ae.train(), image[None])
    ae.eval()


def test_a_detector_refuses_networks_in_training_mode(tiny_global):
    # It scores with BatchNorm-folded copies, which would otherwise hide a train-mode network.
    image, _ = _crop()
    detector = detector_from_weights("patchdiff_tiny")
    detector.autoencoder.train()
    with pytest.raises(ValueError, match="auto-encoder is in training mode"):
        detector.score(image)
    detector.autoencoder.eval()
    detector.model.train()
    with pytest.raises(ValueError, match="detector's model is in training mode"):
        detector.score(image)


def test_patchdiff_sees_the_uint8_reconstruction(tiny_global):
    # The "uint8 round trip": at test time PatchDiff compares the image with the *quantised*
    # reconstruction, exactly the kind of input it was trained on (seed §12.12).
    ae, diff = tiny_global
    image, mask = _crop()
    detector = detector_from_weights("patchdiff_tiny")
    assert isinstance(detector, PatchDiffDetector)
    recon = reconstruct_batch(ae, image[None])
    with torch.no_grad():
        logits = diff(preprocess(np.concatenate([image[None], recon], axis=-1)))
    expected = torch.softmax(logits, 1)[0, 0].numpy()
    result = detector.score(image, mask)
    assert np.allclose(result.anomaly_map, expected, atol=1e-6)
    assert np.array_equal(result.reconstruction, recon[0])
    assert (detector.default_kernel, detector.default_threshold) == (7, 0.6)


def test_error_maps_are_hand_computable():
    x = np.full((1, 16, 16, 3), 100, np.uint8)
    y = np.full((1, 16, 16, 3), 151, np.uint8)
    assert np.allclose(error_map(x, y, "abs"), 51 / 255)
    assert np.allclose(error_map(x, x, "ssim"), 0.0, atol=1e-6)
    # Constant images: SSIM is the luminance term, 1 - (2ab + C1) / (a^2 + b^2 + C1) (to float32's
    # cancellation in the local variances, ~1e-7, relative to C2 = 9e-4).
    a, b, c1 = 100 / 255, 151 / 255, 0.01**2
    assert np.allclose(
        error_map(x, y, "ssim"), 1 - (2 * a * b + c1) / (a * a + b * b + c1), atol=5e-4
    )
    with pytest.raises(ValueError):
        error_map(x, y, "l2")


@pytest.mark.parametrize("name", ["local_rf21", "patchdiff_tiny", "ae_tiny_error"])
def test_every_detector_answers_the_same_calls(tiny_global, name):
    image, mask = _crop()
    detector = detector_from_weights(name)
    assert isinstance(detector, LocalDetector)
    result = detector.score(image, mask)
    assert result.anomaly_map.shape == image.shape[:2] and result.anomaly_map.dtype == np.float32
    assert 0.0 <= float(result.anomaly_map.min()) <= float(result.anomaly_map.max()) <= 1.0
    assert (result.reconstruction is None) == (name == "local_rf21")
    batch = detector.score_crops(np.stack([image, image]))
    assert batch.shape == (2, *image.shape[:2])
    assert np.allclose(batch[0], result.anomaly_map, atol=1e-5)
    found = detect(image, mask, weights=detector, density_kernel=11, threshold=0.5)
    assert found.density_kernel == 11 and found.localisation.density.shape == mask.shape


def test_error_detector_takes_its_default_setting_from_the_autoencoder_card(tiny_global):
    detector = detector_from_weights("ae_tiny_error")
    assert isinstance(detector, ReconstructionErrorDetector) and detector.kind == "abs"
    assert (detector.default_kernel, detector.default_threshold) == (9, 0.3)
    assert detector.card["metrics"] == {"auroc": 0.5} and detector.receptive_field is None


def test_detector_card_is_what_the_built_detector_answers_with(tiny_global):
    for name in ("ae_tiny_error", "patchdiff_tiny"):
        card = detector_card(name)
        assert card == detector_from_weights(name).card
        assert autoencoder_name(card) == "ae_tiny"
    assert "ae_tiny" in detector_card("ae_tiny_error")["description"]
    assert autoencoder_name(detector_card("ae_tiny")) is None  # an AE needs none


@pytest.mark.parametrize("name", ["patchdiff_tiny", "ae_tiny_error"])
def test_a_loaded_autoencoder_is_shared_not_reloaded(tiny_global, name):
    ae, _ = tiny_global
    detector = detector_from_weights(name, autoencoder=ae)
    assert detector.autoencoder is ae
    reloaded = detector_from_weights(name).autoencoder
    assert reloaded is not ae
    pairs = zip(ae.state_dict().values(), reloaded.state_dict().values(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs)


def test_global_detectors_score_full_frames_in_crops_without_a_reconstruction(tiny_global):
    frame = np.random.default_rng(1).integers(0, 256, (600, 800, 3), dtype=np.uint8)
    mask = np.zeros((600, 800), np.uint8)
    mask[300:, 360:440] = 1
    result = detector_from_weights("patchdiff_tiny").score(frame, mask)
    assert result.anomaly_map.shape == (600, 800) and result.crops
    assert result.reconstruction is None


def test_an_autoencoder_is_not_a_detector_and_names_resolve_to_their_autoencoder(tiny_global):
    with pytest.raises(ValueError, match="auto-encoder"):
        detector_from_weights("ae_tiny")
    assert load_autoencoder("patchdiff_tiny").card["name"] == "ae_tiny"
    assert load_autoencoder("ae_tiny_error").card["name"] == "ae_tiny"
    with pytest.raises(ValueError, match="no auto-encoder"):
        load_autoencoder("local_rf21")


def test_patchdiff_refuses_a_three_channel_network(tiny_global):
    ae, _ = tiny_global
    with pytest.raises(ValueError, match="6 input channels"):
        PatchDiffDetector(create_model("patchclass_k21").eval(), ae)


def test_a_patchdiff_refuses_an_autoencoder_replaced_after_its_training(tiny_global):
    ae, diff = tiny_global
    folder = user_weights_dir()
    trained_against = detector_card("ae_tiny_error")["sha256"]
    card = {**detector_card("patchdiff_tiny"), "autoencoder_sha256": trained_against}
    save_weights(diff, card, folder / "patchdiff_tiny.safetensors")
    assert detector_from_weights("patchdiff_tiny").autoencoder is not None  # the same AE: fine
    with torch.no_grad():  # "ae_tiny" retrained: same name, other weights
        next(ae.parameters()).add_(1.0)
    save_weights(ae, {"model": "autoencoder"}, folder / "ae_tiny.safetensors")
    with pytest.raises(WeightsError, match=r"trained against ae_tiny .*retrain"):
        detector_from_weights("patchdiff_tiny")
    with pytest.raises(WeightsError, match="trained against"):
        detector_from_weights("patchdiff_tiny", autoencoder=ae)  # a shared copy is checked too


def test_reconstruction_l1_and_the_flat_colour_bar_are_hand_computable():
    image = np.zeros((2, 2, 3), np.uint8)
    image[0] = 255  # top row white, bottom row black: mean colour 127.5 everywhere
    copy, inverse = image.copy(), 255 - image
    assert reconstruction_l1(image, copy) == 0.0
    assert reconstruction_l1(image, inverse) == 1.0
    assert flat_colour_l1(image) == pytest.approx(0.5)
    assert flat_colour_l1(np.full((3, 5, 3), 77, np.uint8)) == 0.0  # a flat image is its mean
    with pytest.raises(ValueError, match="shapes differ"):
        reconstruction_l1(image, image[:1])
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        flat_colour_l1(image[..., 0])
