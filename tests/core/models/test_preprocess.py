import numpy as np
import pytest
import torch

from core.models.preprocess import IMAGENET_MEAN, IMAGENET_STD, preprocess


def test_single_image_is_normalised_channels_first():
    image = np.zeros((4, 6, 3), np.uint8)
    image[..., 0] = 255
    out = preprocess(image)
    assert out.shape == (1, 3, 4, 6) and out.dtype == torch.float32
    assert torch.allclose(out[0, 0], torch.full((4, 6), (1 - IMAGENET_MEAN[0]) / IMAGENET_STD[0]))
    assert torch.allclose(out[0, 2], torch.full((4, 6), -IMAGENET_MEAN[2] / IMAGENET_STD[2]))


def test_batches_and_tensors_agree():
    rng = np.random.default_rng(0)
    batch = rng.integers(0, 256, (2, 5, 5, 3), dtype=np.uint8)
    assert torch.equal(preprocess(batch), preprocess(torch.from_numpy(batch)))


@pytest.mark.parametrize(
    "bad",
    [np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8)],
)
def test_bad_inputs_are_refused(bad):
    with pytest.raises(ValueError):
        preprocess(bad)


def test_stacked_images_are_normalised_triple_by_triple():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (2, 8, 8, 3), dtype=np.uint8)
    other = rng.integers(0, 256, (2, 8, 8, 3), dtype=np.uint8)
    pair = preprocess(np.concatenate([image, other], axis=-1))  # PatchDiff's image ‖ reconstruction
    assert pair.shape == (2, 6, 8, 8)
    assert torch.equal(pair[:, :3], preprocess(image)) and torch.equal(
        pair[:, 3:], preprocess(other)
    )
    with pytest.raises(ValueError, match="3k"):
        preprocess(np.zeros((8, 8, 4), np.uint8))
