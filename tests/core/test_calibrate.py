"""BatchNorm calibration: statistics measured right, moved by the shift, nothing else touched."""

import numpy as np
import pytest
import torch
from torch import nn

from core.calibrate import (
    MAX_CROPS,
    MIN_CROPS,
    VARIANCE_RATIO,
    batchnorm_layers,
    calibrate_detector,
    footage_crops,
    input_statistics,
    read_footage,
    save_calibrated,
    shift_batchnorm,
    world_reference_crops,
)
from core.data.folder import Sample, write_sample
from core.detect.pipeline import LocalDetector
from core.io.images import write_png
from core.models.preprocess import IMAGENET_MEAN, IMAGENET_STD

torch.set_num_threads(1)


def ramps(n=4, size=32, seed=0):
    """`n` textured RGB crops: colour ramps with grain."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / (size - 1)
    base = np.stack([60 + 80 * x, 60 + 80 * y, 60 + 80 * (1 - x)], axis=-1)
    noise = rng.normal(0, 12, (n, size, size, 3))
    return np.clip(base[None] + noise, 0, 255).round().astype(np.uint8)


def darker(crops, gain=0.6, offset=10):
    return np.clip(crops.astype(np.float64) * gain + offset, 0, 255).round().astype(np.uint8)


class BatchNormOnInput(nn.Module):
    """BatchNorm straight on the normalised image: its input statistics can be computed by hand."""

    def __init__(self):
        super().__init__()
        self.norm = nn.BatchNorm2d(3, affine=False)
        self.head = nn.Conv2d(3, 2, kernel_size=1)

    def forward(self, x):
        return self.head(self.norm(x))


@pytest.fixture
def network():
    torch.manual_seed(0)
    model = BatchNormOnInput().eval()
    model.norm.running_mean.copy_(torch.tensor([0.1, -0.2, 0.3]))
    model.norm.running_var.copy_(torch.tensor([0.5, 1.5, 1.0]))
    return model


def by_hand(crops):
    """Per-channel mean and population variance of the ImageNet-normalised crops (numpy)."""
    x = (crops.astype(np.float64) / 255 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    return x.reshape(-1, 3).mean(axis=0), x.reshape(-1, 3).var(axis=0)


def test_input_statistics_match_a_hand_computation_in_any_batching(network):
    crops = ramps(5)
    mean, var = by_hand(crops)
    for batch_size in (1, 2, 16):
        [(got_mean, got_var)] = input_statistics(network, crops, batch_size=batch_size)
        np.testing.assert_allclose(got_mean.numpy(), mean, atol=1e-5)
        np.testing.assert_allclose(got_var.numpy(), var, rtol=1e-4)


def test_the_shift_moves_the_running_statistics_as_the_formula_says(network):
    reference, target = ramps(4), darker(ramps(4, seed=1))
    moved = shift_batchnorm(network, reference, target, min_crops=1)
    mean_ref, var_ref = by_hand(reference)
    mean_target, var_target = by_hand(target)
    ratio = np.clip(var_target / var_ref, *VARIANCE_RATIO)
    running_mean, running_var = np.array([0.1, -0.2, 0.3]), np.array([0.5, 1.5, 1.0])
    expected_mean = mean_target - (mean_ref - running_mean) * np.sqrt(ratio)
    np.testing.assert_allclose(moved.norm.running_mean.numpy(), expected_mean, atol=1e-4)
    np.testing.assert_allclose(moved.norm.running_var.numpy(), running_var * ratio, rtol=1e-3)
    # The network it was given is untouched, and the copy is in eval mode.
    assert network.norm.running_mean.tolist() == pytest.approx([0.1, -0.2, 0.3])
    assert not moved.training and moved is not network


def normalised_moments(model, crops):
    """Per BatchNorm layer: mean and variance of its normalised output (before any affine)."""
    moments = []
    for layer, (mean, var) in zip(
        batchnorm_layers(model), input_statistics(model, crops), strict=True
    ):
        scale = (layer.running_var.double() + layer.eps).sqrt()
        moments.append(((mean - layer.running_mean.double()) / scale, var / scale**2))
    return moments


def test_a_dimmed_camera_is_normalised_as_the_world_was_in_every_layer():
    # Through a whole PatchClass network, every BatchNorm normalises the dimmer footage, once
    # moved, to the per-channel mean and variance it gave the world.
    from core.models import create_model

    torch.manual_seed(0)
    model = create_model("patchclass_k13").eval()
    reference, target = ramps(4), darker(ramps(4, seed=1), gain=0.85, offset=5)
    moved = shift_batchnorm(model, reference, target, min_crops=1)
    world = normalised_moments(model, reference)
    footage = normalised_moments(moved, target)
    for (m_world, v_world), (m_footage, v_footage) in zip(world, footage, strict=True):
        np.testing.assert_allclose(m_footage.numpy(), m_world.numpy(), atol=2e-3)
        np.testing.assert_allclose(v_footage.numpy(), v_world.numpy(), rtol=2e-2, atol=1e-4)
    unmoved = normalised_moments(model, target)[0][0]
    assert np.abs(unmoved.numpy() - world[0][0].numpy()).max() > 0.05  # there was a shift


def test_equal_reference_and_target_give_the_same_network_and_scores():
    detector = LocalDetector.untrained("patchclass_k13")
    crops = ramps(3, size=64)
    calibrated = calibrate_detector(detector, crops, crops, min_crops=1)
    for a, b in zip(
        batchnorm_layers(detector.model), batchnorm_layers(calibrated.model), strict=True
    ):
        torch.testing.assert_close(a.running_mean, b.running_mean, atol=1e-5, rtol=0)
        torch.testing.assert_close(a.running_var, b.running_var, atol=0, rtol=1e-4)
    np.testing.assert_allclose(
        calibrated.score_batch(crops), detector.score_batch(crops), atol=1e-4
    )


def test_a_silenced_channel_is_not_amplified_past_the_bound(network):
    reference = ramps(4)
    grey = np.repeat(reference.mean(axis=3, keepdims=True).round().astype(np.uint8), 3, axis=3)
    flat = np.full_like(reference, 120)  # no variance at all in any channel
    moved = shift_batchnorm(network, reference, flat, min_crops=1)
    low, _ = VARIANCE_RATIO
    np.testing.assert_allclose(moved.norm.running_var.numpy(), [0.5 * low, 1.5 * low, 1.0 * low])
    assert torch.all(shift_batchnorm(network, reference, grey, min_crops=1).norm.running_var > 0)


def test_calibrate_detector_records_what_it_did_and_leaves_the_base_alone():
    detector = LocalDetector.untrained("patchclass_k13")
    before = [t.clone() for t in detector.model.state_dict().values()]
    calibrated = calibrate_detector(
        detector, darker(ramps(2, size=64)), ramps(3, size=64), source="line A", min_crops=1
    )
    assert calibrated.card["calibration"] == {
        "target_crops": 2,
        "reference_crops": 3,
        "source": "line A",
        "base_sha256": "",
    }
    assert calibrated.name.endswith("+calibrated") and "calibration" not in detector.card
    for old, new in zip(before, detector.model.state_dict().values(), strict=True):
        assert torch.equal(old, new)
    moved = batchnorm_layers(calibrated.model)[0].running_mean
    assert not torch.equal(moved, batchnorm_layers(detector.model)[0].running_mean)


def test_bad_inputs_are_clear_errors(network):
    crops = ramps(2)
    with pytest.raises(ValueError, match="at most"):
        shift_batchnorm(network, crops, np.repeat(crops, MAX_CROPS, axis=0))
    with pytest.raises(ValueError, match=f"at least {MIN_CROPS} crops of the footage"):
        shift_batchnorm(network, crops, crops)  # too few to measure a camera by
    with pytest.raises(ValueError, match="uint8"):
        shift_batchnorm(network, crops, crops.astype(np.float32), min_crops=1)
    with pytest.raises(ValueError, match="even sides"):
        shift_batchnorm(network, crops, crops[:, :31], min_crops=1)
    with pytest.raises(ValueError, match="no BatchNorm"):
        shift_batchnorm(nn.Conv2d(3, 2, 1).eval(), crops, crops, min_crops=1)
    with pytest.raises(ValueError, match="local detectors"):
        calibrate_detector(object(), crops, crops)


def test_saved_calibrated_weights_load_anywhere(tmp_path):
    detector = LocalDetector.untrained("patchclass_k13")
    detector.card["metrics"] = {"fishy_val": {"auroc": 0.9}}
    target = darker(ramps(2, size=64))
    calibrated = calibrate_detector(detector, target, ramps(2, size=64), min_crops=1)
    path = save_calibrated(calibrated, tmp_path / "line.safetensors")
    loaded = LocalDetector.from_weights(path)
    assert loaded.card["calibration"]["target_crops"] == 2
    assert loaded.card["calibrated_from"] == detector.card["name"]
    # The base's figures are not the calibrated network's: kept under another name.
    assert "metrics" not in loaded.card and loaded.card["base_metrics"]["fishy_val"]["auroc"] == 0.9
    crops = ramps(2, size=64)
    np.testing.assert_allclose(loaded.score_batch(crops), calibrated.score_batch(crops), atol=1e-6)
    # Calibrating twice would take the moved statistics for the world's: refused.
    with pytest.raises(ValueError, match="already calibrated"):
        calibrate_detector(loaded, target, ramps(2, size=64), min_crops=1)


# -- footage ---------------------------------------------------------------------------------


def frame_with_track(height=600, width=800):
    image = np.full((height, width, 3), 90, np.uint8)
    mask = np.zeros((height, width), np.uint8)
    for row in range(height // 3, height):
        half = 20 + (row - height // 3) // 3
        mask[row, width // 2 - half : width // 2 + half] = 1
    image[mask == 1] = 150
    return image, mask


def test_footage_crops_use_small_images_whole_and_cut_frames_along_the_track():
    small = ramps(1, size=100)[0]
    crops = footage_crops([(small, None)])
    assert crops.shape == (1, 224, 224, 3) and crops.dtype == np.uint8
    image, mask = frame_with_track()
    cut = footage_crops([(image, mask)], n=64)
    assert len(cut) >= 2 and cut.shape[1:] == (224, 224, 3)
    assert len(footage_crops([(image, mask)], n=2)) == 2
    with pytest.raises(ValueError, match="needs a rail mask"):
        footage_crops([(image, None)])
    with pytest.raises(ValueError, match="no crop"):
        footage_crops([(image, np.zeros_like(mask))])


def test_read_footage_pairs_frames_with_masks_and_names_what_is_missing(tmp_path):
    image, mask = frame_with_track()
    write_png(tmp_path / "frame1.png", image)
    write_png(tmp_path / "frame1_mask.png", mask * 255)
    rail = np.zeros((64, 64), np.uint8)
    rail[:, 20:44] = 1
    write_sample(tmp_path, Sample("crop1", ramps(1, size=64)[0], rail, None, False, None))
    obstacle = np.zeros((64, 64), np.uint8)
    obstacle[10:20, 25:35] = 1
    write_sample(tmp_path, Sample("crop2", ramps(1, size=64)[0], rail, obstacle, True, None))
    footage = read_footage(tmp_path)
    # crop1 whole, frame1 with its mask; crop2 holds an obstacle and is left out
    assert [m is None for _, m in footage] == [True, False]
    assert set(np.unique(footage[1][1])) == {0, 1}
    assert len(read_footage(tmp_path, limit=1)) == 1
    write_png(tmp_path / "frame2.png", image)
    with pytest.raises(FileNotFoundError, match="frame2"):
        read_footage(tmp_path)
    with pytest.raises(FileNotFoundError, match="no such folder"):
        read_footage(tmp_path / "missing")


def test_world_reference_crops_are_rendered_once(tmp_path, monkeypatch):
    monkeypatch.setattr("core.train.data.CACHE_ROOT", tmp_path)
    first = world_reference_crops(n=2, size=64)
    assert first.shape == (2, 64, 64, 3) and first.dtype == np.uint8 and first.std() > 0

    def no_rendering(*args, **kwargs):
        raise AssertionError("rendered again")

    monkeypatch.setattr("core.data.synth.write_world_crops", no_rendering)
    np.testing.assert_array_equal(world_reference_crops(n=2, size=64), first)


def test_calibrate_photos_decodes_everything_first_and_saves_weights(tmp_path, monkeypatch):
    from core.calibrate import calibrate_photos
    from core.io.images import ImageError
    from core.io.weights import save_weights
    from core.models import create_model

    monkeypatch.setattr("core.calibrate.world_reference_crops", lambda *a, **k: ramps(2, 224))
    torch.manual_seed(0)
    base = save_weights(
        create_model("patchclass_k13").eval(), {"localise": {}}, tmp_path / "base.safetensors"
    )
    write_png(tmp_path / "p.png", darker(ramps(1, size=96))[0])
    photo = (tmp_path / "p.png").read_bytes()
    out = tmp_path / "camera.safetensors"
    with pytest.raises(ValueError, match=f"at least {MIN_CROPS} crops"):
        calibrate_photos([(f"{i}.png", photo) for i in range(3)], str(base), out)
    photos = [(f"{i}.png", photo) for i in range(MIN_CROPS)]
    with pytest.raises(ImageError, match="broken.jpg"):
        calibrate_photos([*photos, ("broken.jpg", b"not an image")], str(base), out)
    assert not out.exists()
    written = calibrate_photos(photos, str(base), out)
    card = LocalDetector.from_weights(written).card
    assert written == out and card["calibration"]["target_crops"] == MIN_CROPS
    assert card["calibration"]["source"] == f"{MIN_CROPS} uploaded photos"
