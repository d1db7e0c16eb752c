import numpy as np
import pytest
from PIL import Image

from core.io.images import ImageError
from core.world import negatives as neg
from core.world.obstacles import ObstacleBank


def _valid(image, size):
    assert image.shape == (size, size, 3) and image.dtype == np.uint8


def test_photo_negatives_are_valid_and_deterministic():
    source = neg.PhotoNegatives()
    assert len(source) >= 10  # skimage + sklearn + matplotlib samples
    a = source.sample(np.random.default_rng(1), 64)
    b = source.sample(np.random.default_rng(1), 64)
    _valid(a, 64)
    np.testing.assert_array_equal(a, b)


def test_gravel_is_not_a_negative():
    assert "gravel" not in neg.SKIMAGE_IMAGES


def test_procedural_negatives_vary():
    source = neg.ProceduralNegatives(obstacle_seed=None)
    rng = np.random.default_rng(0)
    images = [source.sample(rng, 48) for _ in range(12)]
    for image in images:
        _valid(image, 48)
    means = [float(i.mean()) for i in images]
    assert np.std(means) > 5  # not twelve copies of one look
    np.testing.assert_array_equal(
        source.sample(np.random.default_rng(3), 48), source.sample(np.random.default_rng(3), 48)
    )


def test_procedural_negatives_with_objects():
    source = neg.ProceduralNegatives(obstacle_seed=0)
    rng = np.random.default_rng(0)
    img = np.zeros((64, 64, 3), np.float32)
    source._bank = ObstacleBank.procedural(0, n=3, px_per_m=30)  # small and fast
    source._objects(img, rng)
    assert img.any()


def test_scene_negatives_pool(monkeypatch):
    calls = []

    def fake_render(self, rng, size):
        calls.append(size)
        return np.full((size, size, 3), 10 * len(calls), np.uint8)

    monkeypatch.setattr(neg.SceneNegatives, "render_window", fake_render)
    source = neg.SceneNegatives(pool_size=2)
    rng = np.random.default_rng(0)
    for _ in range(6):
        _valid(source.sample(rng, 32), 32)
    assert len(calls) == 2 and len(source.pool) == 2  # renders only until the pool is full


def test_folder_and_mixed(tmp_path):
    sub = tmp_path / "class_a"
    sub.mkdir()
    Image.fromarray(np.full((40, 50, 3), 200, np.uint8)).save(sub / "x.jpg")
    folder = neg.FolderNegatives(tmp_path)
    assert len(folder) == 1
    _valid(folder.sample(np.random.default_rng(0), 32), 32)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ImageError, match="no images"):
        neg.FolderNegatives(tmp_path / "empty")
    with pytest.raises(ImageError, match="does not exist"):
        neg.FolderNegatives(tmp_path / "missing")
    mixed = neg.default_negatives(0, image_folder=tmp_path, with_scenes=False)
    assert isinstance(mixed, neg.MixedNegatives)
    assert abs(mixed.probabilities[-1] - 0.5) < 1e-9
    _valid(mixed.sample(np.random.default_rng(0), 32), 32)
    with pytest.raises(ValueError, match="weights"):
        neg.MixedNegatives([folder], [0.0])


def test_negative_set_does_not_depend_on_the_number_of_workers():
    one, sources = neg.negative_set(5, 6, size=32)
    two, sources_two = neg.negative_set(5, 6, size=32, workers=2)
    assert one.shape == (6, 32, 32, 3) and one.dtype == np.uint8
    np.testing.assert_array_equal(one, two)
    assert sources == sources_two and set(sources) <= {"photos", "procedural", "scenes"}
    assert len({image.tobytes() for image in one}) == 6
    with pytest.raises(ValueError, match="n must be"):
        neg.negative_set(5, 0)


def test_negative_kinds_keep_only_some_sources():
    mixed = neg.default_negatives(0, kinds=("procedural",))
    assert [source.name for source in mixed.sources] == ["procedural"]
    assert mixed.probabilities.tolist() == [1.0]
    images, sources = neg.negative_set(5, 4, size=32, kinds=("procedural",))
    assert images.shape == (4, 32, 32, 3) and sources == ["procedural"] * 4
    with pytest.raises(ValueError, match="keep none"):
        neg.default_negatives(0, kinds=("folder",))  # no folder given
