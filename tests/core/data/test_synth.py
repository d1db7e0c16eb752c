import filecmp
import json
from dataclasses import dataclass
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from core.data import synth
from core.data.crops import PolylinePair, cut_crop
from core.data.folder import FolderDataset
from core.world.obstacles import Obstacle, ObstacleBank


@dataclass(frozen=True)
class FakeSpec:
    seed: int
    width: int
    height: int

    def to_json(self):
        return {"seed": self.seed, "width": self.width, "height": self.height}


def _geometry(spec):
    w, h = spec.width, spec.height
    shift = (spec.seed % 7 - 3) * 0.01 * w
    ys = np.arange(h - 1, int(0.35 * h), -4, dtype=float)
    t = (ys - 0.35 * h) / (h - 1 - 0.35 * h)
    cx = w / 2 + shift * t
    left = np.stack([cx - 0.22 * w * t, ys], 1)
    right = np.stack([cx + 0.22 * w * t, ys], 1)
    return [PolylinePair(left, right, True)]


def fake_render(spec, *, window=None, out_size=None, effects=True):
    rng = np.random.default_rng(spec.seed)
    image = rng.integers(60, 160, (spec.height, spec.width, 3)).astype(np.uint8)
    mask = np.zeros((spec.height, spec.width), np.uint8)
    pair = _geometry(spec)[0]
    cv2.fillPoly(mask, [np.concatenate([pair.left, pair.right[::-1]]).astype(np.int32)], 1)
    if window is not None:
        box = tuple(int(round(v)) for v in window)
        size = out_size or (box[2] - box[0], box[3] - box[1])
        image, mask = cut_crop(image, box, size), cut_crop(mask, box, size, nearest=True)
    return SimpleNamespace(image=image, rail_mask=mask, depth_m=None)


def fake_world():
    def sample_scene(seed, *, width=1920, height=1080, with_track=True, style="train"):
        return FakeSpec(int(seed), width, height)

    return sample_scene, fake_render, _geometry


@pytest.fixture
def world(monkeypatch):
    monkeypatch.setattr(synth, "world_renderer", fake_world)


def _bank():
    rgba = np.zeros((60, 30, 4), np.uint8)
    rgba[5:55, 5:25] = (220, 40, 40, 255)
    return ObstacleBank([Obstacle(rgba, 0.6, "post", "objects", "test")])


def test_write_fishy_positives_and_twins(world, tmp_path):
    stats = synth.write_fishy(tmp_path, 5, seed=3, size=(640, 360), bank=_bank())
    assert stats.positives == 5 and stats.clean == 5
    samples = {s.name: s for s in FolderDataset(tmp_path)}
    fishy = sorted(n for n in samples if n.startswith("f"))
    assert len(fishy) == 5 and all("c" + n[1:] in samples for n in fishy)
    for name in fishy:
        pos, twin = samples[name], samples["c" + name[1:]]
        assert pos.image.shape == (224, 224, 3) and pos.has_obstacle and not twin.has_obstacle
        np.testing.assert_array_equal(pos.rail_mask, twin.rail_mask)
        assert set(np.unique(pos.rail_mask)) <= {0, 1}
        left, top, right, bottom = pos.box
        assert 0 <= left < right <= 224 and 0 <= top < bottom <= 224
        in_rail = pos.obstacle_mask * pos.rail_mask
        assert in_rail.sum() >= 100
        # The box is the box of the in-rail obstacle pixels.
        ys, xs = np.nonzero(in_rail)
        assert (left, top, right, bottom) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert not np.array_equal(pos.image, twin.image)
    written = json.loads((tmp_path / "stats.json").read_text())
    assert written["positives"] == 5 and written["categories"] == {"post": 5}
    assert len(json.loads((tmp_path / "index.json").read_text())) == 5


def test_write_fishy_is_byte_identical(world, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    synth.write_fishy(a, 3, seed=9, size=(640, 360), bank=_bank(), obstacles_per_frame=2)
    synth.write_fishy(b, 3, seed=9, size=(640, 360), bank=_bank(), obstacles_per_frame=2)
    cmp = filecmp.dircmp(a, b)
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    assert not cmp.diff_files and not cmp.left_only


def test_write_fishy_with_two_workers_matches_one(world, tmp_path):
    # Forked workers inherit the fake world; the files must not depend on the worker count.
    synth.write_fishy(tmp_path / "one", 3, seed=9, size=(640, 360), bank=_bank())
    synth.write_fishy(tmp_path / "two", 3, seed=9, size=(640, 360), bank=_bank(), workers=2)
    cmp = filecmp.dircmp(tmp_path / "one", tmp_path / "two")
    assert cmp.common and not cmp.diff_files and not cmp.left_only and not cmp.right_only


def test_world_crops_and_synth_frames(world, tmp_path):
    paths = synth.write_world_crops(tmp_path / "crops", 4, seed=1, size=(640, 360))
    assert len(paths) == 4
    for s in FolderDataset(tmp_path / "crops"):
        assert s.image.shape == (224, 224, 3) and not s.has_obstacle and s.rail_mask.any()
    stats = synth.write_synth_frames(tmp_path / "frames", 2, seed=1, size=(320, 180))
    assert stats["frames"] == 2
    record = json.loads((tmp_path / "frames" / "s000000.json").read_text())
    assert record["pairs"][0]["is_main"] and "scene" in record
    assert (tmp_path / "frames" / "s000001_mask.png").exists()


def test_synth_frames_with_obstacles_are_a_whole_frame_evaluation_set(world, tmp_path):
    kwargs = {"seed": 2, "size": (640, 360)}
    stats = synth.write_synth_frames(
        tmp_path / "eval", 8, obstacle_fraction=0.5, bank=_bank(), **kwargs
    )
    synth.write_synth_frames(tmp_path / "plain", 8, **kwargs)
    samples = list(FolderDataset(tmp_path / "eval"))
    positives = [s for s in samples if s.has_obstacle]
    assert len(samples) == 8 and 0 < len(positives) < 8
    assert stats["frames_with_obstacle"] == len(positives) and stats["pastes_failed"] == 0
    for sample in samples:
        # The scene and its obstacle-free rail mask do not depend on the pastes.
        plain = FolderDataset(tmp_path / "plain", require_labels=False)[int(sample.name[1:])]
        np.testing.assert_array_equal(sample.rail_mask, plain.rail_mask)
        record = json.loads((tmp_path / "eval" / f"{sample.name}.json").read_text())
        if not sample.has_obstacle:
            np.testing.assert_array_equal(sample.image, plain.image)
            assert sample.obstacle_mask is None and sample.box is None
            assert "obstacles" not in record
            continue
        in_rail = (sample.obstacle_mask > 0) & (sample.rail_mask > 0)
        assert in_rail.sum() >= 100
        ys, xs = np.nonzero(in_rail)  # the box of the in-rail obstacle pixels, as FishyRails
        assert sample.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        changed = np.any(sample.image != plain.image, axis=2)
        assert changed[sample.obstacle_mask > 0].mean() > 0.5 and not changed[:60].any()
        assert [o["category"] for o in record["obstacles"]] == ["post"]


def test_synth_frames_obstacle_fraction_is_checked(world, tmp_path):
    with pytest.raises(ValueError, match="obstacle_fraction"):
        synth.write_synth_frames(tmp_path, 1, 0, size=(320, 180), obstacle_fraction=1.5)
    every = synth.write_synth_frames(
        tmp_path / "all", 3, 0, size=(640, 360), obstacle_fraction=1.0, bank=_bank()
    )
    assert every["frames_with_obstacle"] == 3


def test_synth_frames_of_the_heldout_style(tmp_path):  # the real world: the fake has no style
    stats = synth.write_synth_frames(
        tmp_path / "held", 1, seed=1, size=(320, 180), world_style="heldout"
    )
    assert stats["world_style"] == "heldout"
    record = json.loads((tmp_path / "held" / "s000000.json").read_text())
    assert record["scene"]["style"] == "heldout"


def test_world_crops_do_not_depend_on_the_number_of_workers(tmp_path):
    # Frame f is a pure function of (seed, f): two worker processes write the same files as one.
    # The real renderer (workers cannot see a monkeypatch), at 32 px to stay fast.
    kwargs = {"size": (640, 360), "max_per_frame": 1, "out": 32}
    one = synth.write_world_crops(tmp_path / "one", 3, seed=4, **kwargs)
    two = synth.write_world_crops(tmp_path / "two", 3, seed=4, workers=2, **kwargs)
    assert [p.name for p in one] == [p.name for p in two]
    # One crop per frame: three different frames.
    assert len({p.name.split("_")[0] for p in one}) == 3
    cmp = filecmp.dircmp(tmp_path / "one", tmp_path / "two")
    assert not cmp.diff_files and not cmp.left_only and not cmp.right_only


def test_make_demo_frame(world):
    demo = synth.make_demo_frame(5, width=640, height=360)
    assert demo.image.shape == (360, 640, 3)
    assert set(np.unique(demo.label)) == {0, 1, 2}
    left, top, right, bottom = demo.obstacle_box
    assert (demo.label[top:bottom, left:right] == 2).any()
    assert demo.record["obstacles"]
    clean = synth.make_demo_frame(5, width=640, height=360, with_obstacle=False)
    assert clean.obstacle_box is None and (clean.label <= 1).all()


def test_bad_arguments(world, tmp_path):
    with pytest.raises(ValueError, match="n must be"):
        synth.write_fishy(tmp_path, 0, seed=1)
    with pytest.raises(ValueError, match="at least 64"):
        synth.write_world_crops(tmp_path, 1, seed=1, size=(10, 10))


def _railsem19_fixture(root):
    from PIL import Image

    from tests.core.data.test_railsem19 import make_rs19

    make_rs19(root, names=("rs07500",))
    ys = list(range(299, 0, -10))
    pair = {"polyline-pair": [[[160, y] for y in ys], [[240, y] for y in ys]]}
    rng = np.random.default_rng(0)
    image = rng.integers(80, 140, (300, 400, 3)).astype(np.uint8)
    Image.fromarray(image).save(root / "jpgs" / "rs07500.jpg")
    ids = np.zeros((300, 400), np.uint8)
    ids[:, 160:241] = 12
    Image.fromarray(ids).save(root / "uint8" / "rs07500.png")
    (root / "jsons" / "rs07500.json").write_text(json.dumps({"objects": [pair]}))
    return root


def test_railsem19_crops_and_fishy(tmp_path):
    root = _railsem19_fixture(tmp_path / "rs19")
    stats = synth.write_railsem19_crops(root, tmp_path / "crops", start=None, end=None)
    assert stats["frames"] == 1 and stats["crops"] == 2  # boxes at midpoint rows 259 and 169
    names = FolderDataset(tmp_path / "crops").names
    assert names == ["rs07500_00", "rs07500_01"]
    stats = synth.write_fishy_railsem19(
        root, tmp_path / "fishy", bank=_bank(), seed=1, start=None, end=None
    )
    assert stats.positives >= 1 and stats.positives == stats.clean
    for sample in FolderDataset(tmp_path / "fishy"):
        assert sample.image.shape == (224, 224, 3)
        if sample.name.startswith("f"):
            assert sample.has_obstacle and (sample.obstacle_mask * sample.rail_mask).sum() >= 100


def test_write_fishy_heldout_world_style_is_recorded(tmp_path):
    stats = synth.write_fishy(tmp_path / "held", 2, 5, world_style="heldout")
    assert stats.positives == 2
    index = json.loads((tmp_path / "held" / "index.json").read_text())
    assert {record["world_style"] for record in index} == {"heldout"}
    assert json.loads((tmp_path / "held" / "stats.json").read_text())["world_style"] == "heldout"
    with pytest.raises(ValueError, match="world_style"):
        synth.write_fishy(tmp_path / "bad", 1, 5, world_style="test")


def test_own_frames_far_bias_places_obstacles_further_away(tmp_path):
    # A straight track narrowing to a horizon at 35 %: one foot point per mask row.
    width, height = 480, 270
    image = np.random.default_rng(0).integers(60, 160, (height, width, 3), dtype=np.uint8)
    mask = np.zeros((height, width), np.uint8)
    pair = _geometry(FakeSpec(3, width, height))[0]
    cv2.fillPoly(mask, [np.concatenate([pair.left, pair.right[::-1]]).astype(np.int32)], 1)
    frames = [(f"f{i}", image, mask) for i in range(3)]

    def feet(out, far_bias):
        synth.write_fishy_frames(frames, out, bank=_bank(), seed=0, variants=12, far_bias=far_bias)
        records = json.loads((out / "index.json").read_text())
        assert json.loads((out / "stats.json").read_text())["far_bias"] == far_bias and records
        return np.array([r["rail_distance_px"] for r in records])

    uniform, far = feet(tmp_path / "uniform", 0.0), feet(tmp_path / "far", 2.0)
    assert np.median(far) < 0.85 * np.median(uniform)  # smaller d: further from the camera
    with pytest.raises(ValueError, match="far_bias"):
        synth.write_fishy_frames(frames, tmp_path / "bad", bank=_bank(), seed=0, far_bias=-1)
