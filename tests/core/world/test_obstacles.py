import json
from collections import Counter

import numpy as np
import pytest
from PIL import Image

from core.io.images import ImageError
from core.world.obstacles import PROCEDURAL, Obstacle, ObstacleBank, draw_obstacle

# Plausible bounding-box widths (m) per drawn category.
WIDTH_RANGES = {
    "person_standing": (0.3, 0.9),
    "car": (3.5, 5.2),
    "tyre": (0.5, 1.1),
    "cow": (1.8, 3.2),
    "barrel": (0.5, 0.75),
    "bicycle": (1.4, 2.2),
}


@pytest.fixture(scope="module")
def drawn():
    rng = np.random.default_rng(0)
    return {name: draw_obstacle(name, rng, px_per_m=60) for name in sorted(PROCEDURAL)}


def test_every_procedural_category_is_a_valid_soft_cutout(drawn):
    for name, ob in drawn.items():
        a = ob.rgba[..., 3]
        assert ob.rgba.dtype == np.uint8 and ob.rgba.shape[2] == 4, name
        assert a.max() == 255 and a.min() == 0, name
        assert ((a > 0) & (a < 255)).any(), f"{name}: edges should be anti-aliased"
        # Shaded, not flat: the opaque pixels hold many different colours.
        solid = ob.rgba[a == 255][:, :3]
        assert len(np.unique(solid.astype(np.int32) @ [65536, 256, 1])) > 50, name
        assert ob.group in ("humans", "animals", "objects", "vehicles")
    for name, (lo, hi) in WIDTH_RANGES.items():
        assert lo <= drawn[name].width_m <= hi, (name, drawn[name].width_m)


def test_drawing_is_deterministic():
    a = draw_obstacle("cow", np.random.default_rng(5), px_per_m=50)
    b = draw_obstacle("cow", np.random.default_rng(5), px_per_m=50)
    np.testing.assert_array_equal(a.rgba, b.rgba)
    with pytest.raises(KeyError, match="known"):
        draw_obstacle("unicorn", np.random.default_rng(0))


def _solid(category, group, width=1.0):
    rgba = np.zeros((8, 8, 4), np.uint8)
    rgba[2:6, 2:6] = 255
    return Obstacle(rgba, width, category, group, "test")


def test_group_sampling_follows_the_seed_weights():
    bank = ObstacleBank(
        [
            _solid("person", "humans"),
            _solid("cow", "animals"),
            _solid("dog", "animals"),
            _solid("box", "objects"),
            _solid("car", "vehicles"),
        ]
    )
    rng = np.random.default_rng(0)
    counts = Counter(bank.sample(rng).group for _ in range(6000))
    assert abs(counts["humans"] / 6000 - 1 / 3) < 0.03
    assert abs(counts["animals"] / 6000 - 1 / 3) < 0.03
    assert abs(counts["objects"] / 6000 - 1 / 6) < 0.03
    assert abs(counts["vehicles"] / 6000 - 1 / 6) < 0.03
    # Categories are uniform within a group.
    animals = Counter(bank.sample(rng).category for _ in range(3000))
    assert abs(animals["cow"] - animals["dog"]) < 0.25 * animals["cow"]


def test_procedural_bank_covers_every_category():
    bank = ObstacleBank.procedural(1, n=len(PROCEDURAL), px_per_m=40)
    assert len(bank) == len(PROCEDURAL)
    assert set(bank.groups) == {"humans", "animals", "objects", "vehicles"}
    assert "person" in bank.categories("humans")


def test_bundled_cutouts():
    bank = ObstacleBank.bundled()
    assert "horse" in bank.categories()
    for ob in bank:
        assert ob.rgba[..., 3].any() and not ob.rgba[..., 3].all()


def test_from_rgba_folder(tmp_path):
    rgba = np.zeros((10, 20, 4), np.uint8)
    rgba[2:8, 2:18] = (10, 200, 10, 255)
    Image.fromarray(rgba).save(tmp_path / "dog_1.png")
    Image.fromarray(rgba).save(tmp_path / "thing.png")
    (tmp_path / "thing.json").write_text(json.dumps({"width_m": 0.7, "group": "objects"}))
    bank = ObstacleBank.from_rgba_folder(tmp_path)
    by_cat = {o.category: o for o in bank}
    assert by_cat["dog"].width_m == 1.0 and by_cat["dog"].group == "animals"  # seed VOC table
    assert by_cat["object"].width_m == 0.7
    (tmp_path / "thing.json").write_text("{bad")
    with pytest.raises(ValueError, match="JSON"):
        ObstacleBank.from_rgba_folder(tmp_path)
    with pytest.raises(ImageError):
        ObstacleBank.from_rgba_folder(tmp_path / "none")


def test_from_voc(tmp_path):
    from tests.core.data.test_voc import make_voc

    bank = ObstacleBank.from_voc(make_voc(tmp_path))
    (cow,) = list(bank)
    assert cow.category == "cow" and cow.group == "animals" and cow.width_m == 2.0


def test_obstacle_validation():
    with pytest.raises(ValueError, match="transparent"):
        Obstacle(np.zeros((4, 4, 4), np.uint8), 1.0, "x", "objects", "t")
    with pytest.raises(ValueError, match="group"):
        _solid("x", "plants")
    with pytest.raises(ValueError, match="at least one"):
        ObstacleBank([])


def test_sample_procedural_draws_one_obstacle():
    from core.world.obstacles import sample_procedural

    ob = sample_procedural(np.random.default_rng(3), px_per_m=40)
    assert ob.source.startswith("procedural:") and ob.rgba[..., 3].any()
