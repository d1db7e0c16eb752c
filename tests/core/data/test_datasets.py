import numpy as np
import pytest
from PIL import Image

from core.data import synth
from core.data.datasets import ImageFolder, NegativeImages, RailSem19Crops, WorldCrops
from core.world.negatives import ProceduralNegatives


def test_image_folder(tmp_path):
    (tmp_path / "sub").mkdir()
    Image.fromarray(np.zeros((5, 6, 3), np.uint8)).save(tmp_path / "a.png")
    Image.fromarray(np.zeros((7, 8, 3), np.uint8)).save(tmp_path / "sub" / "b.jpg")
    assert len(ImageFolder(tmp_path)) == 1
    deep = ImageFolder(tmp_path, recursive=True)
    names = [deep[i][0] for i in range(len(deep))]
    assert names == ["a", "sub/b"] and deep[1][1].shape == (7, 8, 3)


def test_negative_images_are_order_independent():
    ds = NegativeImages(ProceduralNegatives(obstacle_seed=None), n=5, seed=2, size=32)
    later = ds[3]
    _ = ds[0]
    np.testing.assert_array_equal(ds[3], later)
    with pytest.raises(IndexError):
        ds[5]


def test_world_crops_with_a_fake_world(monkeypatch):
    from tests.core.data.test_synth import fake_world

    monkeypatch.setattr(synth, "world_renderer", fake_world)
    ds = WorldCrops(3, seed=1, size=(640, 360), out=64)
    sample = ds[2]
    assert sample.image.shape == (64, 64, 3) and sample.rail_mask.shape == (64, 64)
    assert set(np.unique(sample.rail_mask)) <= {0, 1} and sample.rail_mask.any()
    np.testing.assert_array_equal(ds[2].image, sample.image)


def test_railsem19_crops(tmp_path):
    import json

    from tests.core.data.test_railsem19 import make_rs19

    make_rs19(tmp_path, names=("rs00000",))
    # A long straight pair: d = 80 px, crops of side 160 fit a 400 x 300 frame.
    ys = list(range(299, 0, -10))
    pair = {"polyline-pair": [[[160, y] for y in ys], [[240, y] for y in ys]]}
    Image.fromarray(np.full((300, 400, 3), 90, np.uint8)).save(tmp_path / "jpgs" / "rs00000.jpg")
    ids = np.zeros((300, 400), np.uint8)
    ids[:, 160:241] = 12
    Image.fromarray(ids).save(tmp_path / "uint8" / "rs00000.png")
    (tmp_path / "jsons" / "rs00000.json").write_text(json.dumps({"objects": [pair]}))
    ds = RailSem19Crops(tmp_path, out=32)
    assert len(ds) >= 1
    crop = ds[0]
    assert crop.image.shape == (32, 32, 3) and crop.rail_mask.max() == 1
    assert crop.name == "rs00000_00"
