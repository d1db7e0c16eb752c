import json

import numpy as np
import pytest
import torch
from torch import nn

from core.detect import pipeline
from core.detect.pipeline import DetectionResult, LocalDetector, detect
from core.detect.tiling import TilingConfig
from core.models.preprocess import IMAGENET_MEAN, IMAGENET_STD

torch.set_num_threads(1)


class RedIsAnomaly(nn.Module):
    """Fake PatchClass: P(not railway) = red / 255 at every pixel."""

    receptive_field = 21

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        red = x[:, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]
        p = red.clamp(1e-6, 1 - 1e-6)
        return torch.stack([torch.log(p), torch.log1p(-p)], dim=1)


def fake_detector(**card) -> LocalDetector:
    card = {"name": "fake", "localise": {"density_kernel": 3, "threshold": 0.5}} | card
    return LocalDetector(RedIsAnomaly().eval(), card, tiling=TilingConfig(batch_size=4))


def red_image(shape, value=0) -> np.ndarray:
    image = np.zeros((*shape, 3), np.uint8)
    image[..., 0] = value
    return image


def test_crop_sized_image_is_scored_whole_at_native_scale():
    image = red_image((75, 101))  # odd sides: padded for the network, cropped back
    image[20:30, 40:60, 0] = 255
    score = fake_detector().score(image, np.ones((75, 101), np.uint8))
    assert score.anomaly_map.shape == (75, 101) and score.anomaly_map.dtype == np.float32
    np.testing.assert_allclose(score.anomaly_map, image[..., 0] / 255.0, atol=1e-5)
    assert score.coverage.all() and score.crops == [] and score.mask_source == "given"


def test_large_frame_is_tiled_along_the_track():
    height, width = 600, 800
    image = red_image((height, width), 40)
    mask = np.zeros((height, width), np.uint8)
    mask[150:, 330:470] = 1
    score = fake_detector().score(image, mask)
    assert score.crops, "a frame larger than 512 px must be cut into crops"
    covered = score.coverage
    np.testing.assert_allclose(score.anomaly_map[covered], 40 / 255.0, atol=2e-3)
    assert not score.anomaly_map[~covered].any()
    assert (covered & (mask == 1)).mean() / mask.mean() > 0.95


def test_a_frame_is_localised_in_its_crops_at_the_crops_scale():
    from core.detect.localise import density_map
    from core.detect.tiling import crop_density

    height, width = 600, 800
    image = red_image((height, width), 40)
    mask = np.zeros((height, width), np.uint8)
    mask[150:, 330:470] = 1
    image[400:440, 380:420, 0] = 255  # an obstacle on the track
    score = fake_detector().score(image, mask)
    n = len(score.crops)
    assert score.crop_maps.shape == score.crop_masks.shape == (n, 224, 224)
    rho = score.density(3)
    expected = crop_density(score.crops, score.crop_maps, score.crop_masks, (height, width), 3)
    np.testing.assert_array_equal(rho, expected)
    result = detect(image, mask, fake_detector())
    np.testing.assert_array_equal(result.localisation.density, rho)
    x, y = result.localisation.centroid_xy
    assert result.localisation.found and 380 <= x < 420 and 400 <= y < 440
    # A crop-sized image keeps the plain density of its map.
    crop = fake_detector().score(image[:224, :224], mask[:224, :224])
    assert crop.crop_maps is None
    np.testing.assert_array_equal(crop.density(3), density_map(crop.anomaly_map, crop.rail_mask, 3))


def test_missing_mask_is_proposed(monkeypatch):
    proposed = np.zeros((64, 64), np.uint8)
    proposed[:, 20:40] = 1
    monkeypatch.setattr(
        pipeline, "propose_rail_mask", lambda image, weights="railmask", **kwargs: proposed
    )
    score = fake_detector().score(red_image((64, 64)))
    assert score.mask_source == "proposed"
    np.testing.assert_array_equal(score.rail_mask, proposed)


def _track_probability(shape=(64, 64)) -> np.ndarray:
    """P(rail): a sure track (0.8) with an obstacle hole (0.05) and a 0.2 fringe beside it."""
    probability = np.zeros(shape, np.float32)
    probability[:, 20:40] = 0.8
    probability[30:36, 26:34] = 0.05  # an obstacle the network does not call rail
    probability[:, 40:44] = 0.2  # the uncertain fringe beside the track
    return probability


@pytest.mark.parametrize(
    ("card", "proposer"),
    [
        (None, "railmask"),
        ({}, "railmask"),
        ({"proposer": None}, "railmask"),
        ({"proposer": "runs/line_railmask.safetensors"}, "runs/line_railmask.safetensors"),
    ],
)
def test_card_proposer_is_the_adapted_one_where_the_card_names_it(card, proposer):
    assert pipeline.card_proposer(card) == proposer


def test_detection_looks_inside_the_confident_track_with_its_holes_filled(monkeypatch):
    from core.detect import railmask

    asked = []

    def fake_probability(image, weights="railmask"):
        asked.append(weights)
        return _track_probability(image.shape[:2])

    monkeypatch.setattr(railmask, "rail_probability", fake_probability)
    detector = fake_detector(proposer="my_line_railmask")
    mask = detector.score(red_image((64, 64))).rail_mask
    assert mask[30:36, 26:34].all(), "the obstacle the track encloses stays inside the mask"
    assert not mask[:, 40:44].any(), "the P(rail) = 0.2 fringe is left out"
    assert mask[:, 20:40].all() and mask.sum() == 64 * 20
    generous = detector.propose(red_image((64, 64)), generous=True)
    assert generous[:, 20:44].all(), "the seed's generous mode keeps the fringe"
    assert asked == ["my_line_railmask", "my_line_railmask"]


def test_detect_uses_card_defaults_and_reports_json():
    image = red_image((64, 64))
    image[28:36, 28:36, 0] = 255
    mask = np.ones((64, 64), np.uint8)
    result = detect(image, mask, weights=fake_detector())
    assert isinstance(result, DetectionResult)
    assert (result.density_kernel, result.threshold) == (3, 0.5)
    assert result.localisation.found and result.localisation.centroid_xy == (31, 31)
    payload = result.to_json()
    json.dumps(payload)  # JSON-ready
    for key in ("found", "centroid_xy", "regions", "density_kernel", "threshold", "mask_source"):
        assert key in payload
    assert payload["weights"] == "fake" and payload["mask_source"] == "given"
    # explicit K_d / θ win over the card; a 51 px window dilutes the 8 px blob below θ
    quiet = detect(image, mask, weights=fake_detector(), density_kernel=51, threshold=0.5)
    assert (quiet.density_kernel, quiet.threshold) == (51, 0.5) and not quiet.localisation.found


def test_detector_is_not_mutated_by_calls():
    detector = fake_detector()
    before = dict(detector.card)
    detect(red_image((32, 32)), np.ones((32, 32), np.uint8), weights=detector, threshold=0.1)
    assert detector.card == before and detector.default_threshold == 0.5


def test_card_without_localise_falls_back_to_paper_setting():
    detector = LocalDetector(RedIsAnomaly(), {"name": "bare"})
    assert (detector.default_kernel, detector.default_threshold) == (11, 0.95)
    assert detector.receptive_field == 21


def test_bad_inputs_are_refused():
    detector = fake_detector()
    with pytest.raises(ValueError, match="uint8"):
        detector.score(np.zeros((32, 32, 3), np.float32), np.ones((32, 32)))
    with pytest.raises(ValueError, match="size"):
        detector.score(red_image((32, 32)), np.ones((31, 32)))
    with pytest.raises(ValueError, match="rail mask"):
        detector.anomaly_map(red_image((600, 700)))


def test_untrained_patchclass_runs_end_to_end():
    detector = LocalDetector.untrained("patchclass_k21")
    result = detect(red_image((48, 48), 128), np.ones((48, 48), np.uint8), weights=detector)
    anomaly = result.score.anomaly_map
    assert anomaly.shape == (48, 48) and 0.0 <= anomaly.min() and anomaly.max() <= 1.0
    assert detector.receptive_field == 21


def test_detectors_are_cached_per_weights_name(tmp_path):
    from core.io.weights import save_weights
    from core.models import create_model

    card = {"model": "patchclass_k21", "localise": {"density_kernel": 7, "threshold": 0.6}}
    path = save_weights(create_model("patchclass_k21"), card, tmp_path / "cached.safetensors")
    first = pipeline.load_detector(str(path))
    assert pipeline.load_detector(str(path)) is first
    assert (first.default_kernel, first.default_threshold) == (7, 0.6)
    result = detect(red_image((32, 32), 90), np.ones((32, 32), np.uint8), weights=path)
    assert result.weights == str(path) and result.density_kernel == 7


def test_model_in_training_mode_is_refused():
    detector = LocalDetector(RedIsAnomaly().train(), {})
    with pytest.raises(ValueError, match="eval"):
        detector.score(red_image((32, 32)), np.ones((32, 32), np.uint8))


def test_batched_crops_equal_single_crops():
    detector = fake_detector()
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (5, 33, 41, 3), dtype=np.uint8)
    batched = detector.score_crops(images)
    assert batched.shape == (5, 33, 41)
    for image, scores in zip(images, batched, strict=True):
        np.testing.assert_allclose(scores, detector.score_crops(image[None])[0], atol=1e-6)
