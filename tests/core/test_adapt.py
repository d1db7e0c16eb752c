import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from core import adapt as adapt_module
from core.adapt import (
    AdaptSettings,
    LineFrame,
    adapt,
    adapt_recipe,
    read_line_frames,
    split_frames,
    table,
)
from core.config import parse_recipe
from core.data.folder import FolderDataset
from core.io.images import write_png
from core.io.weights import WEIGHTS_DIR, load_card, load_weights
from core.train.data import PatchPools, with_folder_objects

torch.set_num_threads(1)


def track_frame(seed: int, size=(480, 270)) -> tuple[np.ndarray, np.ndarray]:
    """A frame whose rail mask is a straight track narrowing towards a horizon at 40 %."""
    width, height = size
    rng = np.random.default_rng(seed)
    image = rng.integers(60, 120, (height, width, 3), dtype=np.uint8)
    mask = np.zeros((height, width), np.uint8)
    horizon = int(0.4 * height)
    for y in range(horizon, height):
        t = (y - horizon) / (height - horizon)
        half = 4 + t * 0.25 * width
        left, right = int(width / 2 - half), int(width / 2 + half)
        mask[y, left:right] = 1
        image[y, left:right] = (150, 140, 130)
        image[y, left : left + 3] = image[y, right - 3 : right] = 220  # the rails
    return image, mask


def line_folder(tmp_path, n: int, *, masks: bool = True):
    folder = tmp_path / "frames"
    for i in range(n):
        image, mask = track_frame(i)
        write_png(folder / f"f{i:02d}.png", image)
        if masks:
            write_png(folder / f"f{i:02d}_mask.png", mask * 255)  # 0/255 is accepted
    return folder


def test_read_line_frames_reads_masks_given_as_0_255(tmp_path):
    frames = read_line_frames(line_folder(tmp_path, 3))
    assert [f.name for f in frames] == ["f00", "f01", "f02"]
    assert all(f.mask_source == "given" for f in frames)
    assert set(np.unique(frames[0].rail_mask)) == {0, 1}
    np.testing.assert_array_equal(frames[1].rail_mask, track_frame(1)[1])


def test_read_line_frames_without_masks_names_them_or_proposes(tmp_path, monkeypatch):
    folder = line_folder(tmp_path, 2, masks=False)
    with pytest.raises(FileNotFoundError, match="2 of 2 frames have no NAME_mask.png.*--propose"):
        read_line_frames(folder)
    proposed = np.zeros((270, 480), np.uint8)
    proposed[200:, 200:280] = 1
    monkeypatch.setattr(
        "core.detect.railmask.propose_rail_mask", lambda image, weights="railmask": proposed
    )
    frames = read_line_frames(folder, propose=True)
    assert [f.mask_source for f in frames] == ["proposed", "proposed"]
    np.testing.assert_array_equal(frames[0].rail_mask, proposed)


def test_read_line_frames_refuses_a_mask_of_another_size(tmp_path):
    folder = line_folder(tmp_path, 1)
    write_png(folder / "f00_mask.png", np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="f00_mask.png"):
        read_line_frames(folder)


def test_split_is_seeded_disjoint_and_keeps_a_minimum_held_out():
    image, mask = np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.uint8)
    frames = [LineFrame(f"n{i:02d}", image, mask, "given") for i in range(12)]
    train, held = split_frames(frames, 0.25, 3, seed=0)
    assert len(held) == 3 and len(train) == 9
    assert not {f.name for f in train} & {f.name for f in held}
    again = split_frames(list(reversed(frames)), 0.25, 3, seed=0)  # by name, not by position
    assert [f.name for f in again[1]] == [f.name for f in held]
    assert len(split_frames(frames, 0.1, 3, seed=0)[1]) == 3  # the minimum wins
    with pytest.raises(ValueError, match="at least 5"):
        split_frames(frames[:4], 0.25, 3, seed=0)


def test_adapt_recipe_starts_from_the_base_and_trains_on_the_line(tmp_path):
    card = load_card("local_rf21")
    settings = AdaptSettings(out=tmp_path / "my_line.safetensors", steps=123, lr=0.01)
    config = adapt_recipe(card, settings, tmp_path / "crops")
    recipe = parse_recipe(config)
    assert recipe.recipe.name == "my_line"
    assert recipe.train.init_weights.endswith("local_rf21.safetensors")
    assert (recipe.train.steps, recipe.train.lr) == (123, 0.01)
    # L2-SP toward the base by default; 0 is plain fine-tuning.
    assert recipe.train.anchor == adapt_module.ANCHOR > 0
    plain = AdaptSettings(out=tmp_path / "my_line.safetensors", anchor=0.0)
    assert parse_recipe(adapt_recipe(card, plain, tmp_path / "crops")).train.anchor == 0.0
    assert recipe.data.objects_folder == str((tmp_path / "crops").resolve())
    # The base's colour-constancy augmentation and sampling carry over unchanged.
    assert recipe.augment == parse_recipe(card["resolved_config"]).augment
    assert recipe.sampling == parse_recipe(card["resolved_config"]).sampling
    assert recipe.data.crops == adapt_module.WORLD_MIX["crops"]


def test_adapt_recipe_refuses_weights_that_are_not_local(tmp_path):
    with pytest.raises(ValueError, match="not a local detector"):
        adapt_recipe(load_card("railmask"), AdaptSettings(out=tmp_path / "x.safetensors"), tmp_path)


def test_settings_refuse_bad_values(tmp_path):
    with pytest.raises(ValueError, match=".safetensors"):
        AdaptSettings(out=tmp_path / "x.pt")
    with pytest.raises(ValueError, match="holdout"):
        AdaptSettings(out=tmp_path / "x.safetensors", holdout=1.0)
    with pytest.raises(ValueError, match="anchor"):
        AdaptSettings(out=tmp_path / "x.safetensors", anchor=-0.01)
    with pytest.raises(ValueError, match="far_bias"):
        AdaptSettings(out=tmp_path / "x.safetensors", far_bias=5.0)


def test_folder_objects_join_objects_and_positives(tmp_path):
    from core.data.synth import write_fishy_frames
    from core.world.obstacles import ObstacleBank

    frames = [(f"f{i}", *track_frame(i)) for i in range(2)]
    write_fishy_frames(frames, tmp_path / "set", bank=ObstacleBank.procedural(0, 20), seed=0)
    size = 64
    pools = PatchPools(
        images=np.zeros((2, size, size, 3), np.uint8),
        masks=np.ones((2, size, size), np.uint8),
        negatives=np.zeros((1, size, size, 3), np.uint8),
        description={},
    )
    n_pairs = len(FolderDataset(tmp_path / "set")) // 2
    joined = with_folder_objects(pools, tmp_path / "set", size)
    assert len(joined.object_images) == n_pairs and len(joined.images) == 2 + n_pairs
    assert (joined.object_masks == 2).any(axis=(1, 2)).all()  # every object crop has its obstacle
    assert not (joined.masks[2:] == 2).any()  # clean twins carry no obstacle label
    assert "folder_objects" in joined.description


def fake_world(config, **kwargs):
    """The small world part, without rendering: striped rail crops and noise negatives."""
    rng = np.random.default_rng(0)
    size = config.crop_size
    images = np.full((4, size, size, 3), 90, np.uint8)
    images[:, :, ::4] = 200
    masks = np.zeros((4, size, size), np.uint8)
    masks[:, :, size // 4 : 3 * size // 4] = 1
    negatives = rng.integers(0, 256, (4, size, size, 3), dtype=np.uint8)
    pools = PatchPools(images, masks, negatives, {"positives": "fake world"}, ("procedural",) * 4)
    return with_folder_objects(pools, Path(config.objects_folder), size)


def tiny_settings(out: Path, **overrides) -> AdaptSettings:
    """Settings for an end-to-end run in seconds: one pasting variant, a small bank, one thread."""
    return AdaptSettings(
        out=out, variants=1, holdout_variants=1, bank_size=12, threads=1, **overrides
    )


def test_adapt_end_to_end_writes_weights_card_recipe_and_table(tmp_path, monkeypatch):
    monkeypatch.setattr("core.train.data.prepare_patch_pools", fake_world)
    frames = read_line_frames(line_folder(tmp_path, 6))
    out = tmp_path / "weights" / "my_line.safetensors"
    events = []
    settings = tiny_settings(out, steps=3)
    result = adapt(frames, settings, progress=events.append)

    loaded = load_weights(out)  # sha256 checked against the card
    card = loaded.card
    assert card["adapt"]["base"] == "local_rf21"
    assert card["adapt"]["pasting"]["variants"] == 1 and card["adapt"]["pasting"]["far_bias"] == 0
    assert len(card["adapt"]["frames"]["holdout"]) == 3
    assert card["adapt"]["before"]["n"] == card["adapt"]["after"]["n"] > 0
    picked = (result.after["k_pick"], result.after["theta_pick"])
    assert (card["localise"]["density_kernel"], card["localise"]["threshold"]) == picked
    assert card["localise"]["pick"]["rule"] == "bounded"  # on the line's held-out frames
    assert card["localise"]["pick"]["f1"] == result.after["f1_pick"]
    assert card["resolved_config"]["eval"]["pick"] == "bounded"
    assert card["metrics"]["line_holdout"] == result.after
    assert card["resolved_config"]["train"]["init_weights"].endswith("local_rf21.safetensors")
    # The recipe beside the weights parses to the recipe on the card.
    recipe_text = out.with_suffix(".toml").read_text()
    assert recipe_text.startswith("# Written by core adapt")
    assert tomllib.loads(recipe_text) == card["resolved_config"]
    rows = table(result.before, result.after)
    assert [r["weights"] for r in rows] == ["before", "after"]
    assert rows[0]["auroc"] == result.before["auroc"]
    assert any(e.get("phase") == "train" and "step" in e for e in events)
    assert json.loads(out.with_suffix(".json").read_text())["name"] == "my_line"


def test_uploaded_photos_become_frames_and_bad_ones_write_nothing(tmp_path):
    from core.adapt import write_uploaded_frames
    from core.io.images import ImageError, encode_png

    png = encode_png(track_frame(0)[0])
    uploads = [("cab view.jpg", png), ("cab view.png", png), ("x/../y.png", png)]
    uploads += [("a.png", png), ("b.png", png)]
    names = write_uploaded_frames(uploads, tmp_path / "frames")
    assert names == ["cab_view", "cab_view_2", "y", "a", "b"]
    written = sorted(p.name for p in (tmp_path / "frames").iterdir())
    assert written == ["a.png", "b.png", "cab_view.png", "cab_view_2.png", "y.png"]
    with pytest.raises(ImageError, match="broken.png"):
        write_uploaded_frames([*uploads[:4], ("broken.png", b"not an image")], tmp_path / "other")
    assert not (tmp_path / "other").exists()
    with pytest.raises(ValueError, match="5 to 20 photos"):
        write_uploaded_frames(uploads[:2], tmp_path / "few")


def fake_frame_pool(config, working_size, *, validation=False, **kwargs):
    """The proposer's world part without rendering: the line's own frames only."""
    from core.train.data import FramePool, _read_frames_folder, frame_shape

    images, masks = _read_frames_folder(Path(config.frames_folder), frame_shape(working_size))
    negatives = np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)
    return FramePool(images, masks, negatives, {"frames": "fake world"})


def test_adapt_fine_tunes_the_proposer_with_enough_given_masks(tmp_path, monkeypatch):
    from core.adapt import MIN_RAILMASK_FRAMES, adapt_railmask

    monkeypatch.setattr("core.train.data.prepare_frame_pool", fake_frame_pool)
    frames = read_line_frames(line_folder(tmp_path, MIN_RAILMASK_FRAMES + 2))
    settings = AdaptSettings(
        out=tmp_path / "w" / "line.safetensors", railmask=True, railmask_steps=2, threads=1
    )
    events = []
    few = adapt_railmask(frames[:5], frames[5:], settings, progress=events.append)
    assert "skipped" in few and "needs 20" in few["skipped"]
    result = adapt_railmask(frames[:20], frames[20:], settings, progress=events.append)
    weights = tmp_path / "w" / "line_railmask.safetensors"
    assert result["weights"] == str(weights) and result["frames"] == 20 and result["holdout"] == 2
    card = load_weights(weights).card
    assert card["resolved_config"]["data"]["frames_folder"].endswith("railmask_frames")
    assert card["resolved_config"]["train"]["init_weights"].endswith("railmask.safetensors")
    assert card["metrics"]["line_holdout"] == result["after"]
    assert 0.0 <= result["before"]["iou"] <= 1.0 and 0.0 <= result["after"]["iou"] <= 1.0


def test_a_detector_proposes_with_the_proposer_its_card_names(monkeypatch):
    from core.detect.pipeline import LocalDetector

    asked = []

    def fake_propose(image, weights="railmask", **kwargs):
        asked.append(weights)
        return np.ones(image.shape[:2], np.uint8)

    monkeypatch.setattr("core.detect.pipeline.propose_rail_mask", fake_propose)
    detector = LocalDetector.from_weights("local_rf21")
    image = np.zeros((64, 64, 3), np.uint8)
    detector.score(image)
    detector.card["proposer"] = "/somewhere/line_railmask.safetensors"
    detector.score(image)
    assert asked == ["railmask", "/somewhere/line_railmask.safetensors"]


def test_adapt_with_an_ensemble_trains_each_member_and_averages_them(tmp_path, monkeypatch):
    from core.config import load_recipe
    from core.detect.pipeline import LocalDetector

    monkeypatch.setattr("core.train.data.prepare_patch_pools", fake_world)
    frames = read_line_frames(line_folder(tmp_path, 6))
    out = tmp_path / "weights" / "my_line.safetensors"
    settings = tiny_settings(out, steps=2, ensemble=("local_rf13",))
    result = adapt(frames, settings)

    card = load_weights(out).card
    assert card["model"] == "ensemble" and card["receptive_field"] == 21
    assert card["model_config"]["members"] == ["patchclass_k21", "patchclass_k13"]
    assert card["adapt"]["base"] == "local_rf21 + local_rf13"
    # One recipe per member beside the weights, each starting from its own base.
    members = [load_recipe(out.with_name(f"my_line.m{i}.toml")) for i in range(2)]
    assert [m.model.name for m in members] == ["patchclass_k21", "patchclass_k13"]
    assert members[1].train.init_weights.endswith("local_rf13.safetensors")
    assert members[0].data.objects_folder == members[1].data.objects_folder
    ensemble_recipe = tomllib.loads(out.with_suffix(".toml").read_text())
    assert ensemble_recipe == card["resolved_config"]
    assert ensemble_recipe["recipe"]["kind"] == "ensemble"
    assert [Path(p).name for p in ensemble_recipe["ensemble"]["members"]] == [
        "my_line.m0.toml",
        "my_line.m1.toml",
    ]
    assert [m["sha256"] for m in card["members"]] == [
        load_card(m["weights"])["sha256"] for m in card["members"]
    ]
    # The ensemble's map is the mean of its trained members' maps.
    crop = np.asarray(frames[0].image[-96:, 192:288])
    detectors = [LocalDetector.from_weights(m["weights"]) for m in card["members"]]
    maps = [detector.score_crops(crop[None]) for detector in detectors]
    ensemble_map = LocalDetector.from_weights(out).score_crops(crop[None])
    np.testing.assert_allclose(ensemble_map, np.mean(maps, axis=0), atol=1e-5)
    assert result.before["n"] == result.after["n"] > 0


def test_adapt_with_an_ensemble_and_the_proposer_together(tmp_path, monkeypatch):
    from core.adapt import MIN_RAILMASK_FRAMES

    monkeypatch.setattr("core.train.data.prepare_patch_pools", fake_world)
    monkeypatch.setattr("core.train.data.prepare_frame_pool", fake_frame_pool)
    frames = read_line_frames(line_folder(tmp_path, MIN_RAILMASK_FRAMES + 8))
    out = tmp_path / "weights" / "my_line.safetensors"
    settings = tiny_settings(
        out, steps=1, ensemble=("local_rf13",), railmask=True, railmask_steps=1
    )
    result = adapt(frames, settings)

    card = load_weights(out).card
    assert card["model"] == "ensemble" and len(card["members"]) == 2
    proposer = card["adapt"]["railmask"]
    assert proposer["frames"] == len(result.frames["adapt"]) >= MIN_RAILMASK_FRAMES
    assert Path(proposer["weights"]).is_file()
    # The ensemble's card names the adapted proposer exactly when it beat the shipped one.
    beat = proposer["after"]["iou"] > proposer["before"]["iou"]
    assert card.get("proposer") == (proposer["weights"] if beat else None)


def test_settings_refuse_an_ensemble_member_named_twice(tmp_path):
    with pytest.raises(ValueError, match="named once"):
        AdaptSettings(out=tmp_path / "x.safetensors", ensemble=("local_rf21",))
    with pytest.raises(ValueError, match="named once"):
        AdaptSettings(out=tmp_path / "x.safetensors", ensemble=("local_rf51", "local_rf51"))


def test_adapt_refuses_the_same_weights_by_name_and_by_path(tmp_path):
    frames = read_line_frames(line_folder(tmp_path, 6))
    out = tmp_path / "weights" / "x.safetensors"
    by_path = str(WEIGHTS_DIR / "local_rf21.safetensors")
    settings = AdaptSettings(out=out, ensemble=(by_path,), threads=1)
    with pytest.raises(ValueError, match="same weights"):
        adapt(frames, settings)
    assert not (settings.folder / "line_crops").exists()


def test_the_before_row_of_an_ensemble_is_named_by_its_cards(tmp_path):
    from core.adapt import base_detector

    by_path = str(WEIGHTS_DIR / "local_rf13.safetensors")
    settings = AdaptSettings(out=tmp_path / "x.safetensors", ensemble=(by_path,))
    cards = [load_card(base) for base in settings.bases]
    assert base_detector(settings, cards).name == "local_rf21 + local_rf13"


def test_an_ensemble_member_that_is_not_local_is_refused_before_any_pasting(tmp_path):
    frames = read_line_frames(line_folder(tmp_path, 6))
    out = tmp_path / "weights" / "x.safetensors"
    settings = AdaptSettings(out=out, ensemble=("railmask",), threads=1)
    with pytest.raises(ValueError, match="not a local detector"):
        adapt(frames, settings)
    assert not (settings.folder / "line_crops").exists()
    assert not list(out.parent.glob("*.toml"))  # no member recipe written either


def test_an_ensemble_named_as_the_base_is_adapted_member_by_member(tmp_path, monkeypatch):
    from core.__main__ import main
    from core.adapt import ensemble_bases

    members = ensemble_bases("local_rf21_rf51")
    assert [Path(m).name for m in members] == ["local_rf21.safetensors", "local_rf51.safetensors"]
    assert all(Path(m).is_file() for m in members)
    assert ensemble_bases("local_rf21") == ("local_rf21",)
    from core.io.weights import load_weights, save_weights
    from core.models.ensemble import ensemble_of

    pair = ensemble_of([load_weights(Path(m)).model for m in members])
    save_weights(pair, {"members": [{"model": "patchclass_k21"}]}, tmp_path / "bad.safetensors")
    with pytest.raises(ValueError, match="without its members' weights"):
        ensemble_bases(str(tmp_path / "bad.safetensors"))
    seen = {}

    def fake_adapt(frames, settings, progress=None):
        seen["settings"] = settings
        raise RuntimeError("stand-in: stop before training")

    monkeypatch.setattr(adapt_module, "adapt", fake_adapt)
    frames = line_folder(tmp_path, 6)
    args = ["adapt", "--frames", str(frames), "--out", str(tmp_path / "x.safetensors")]
    with pytest.raises(RuntimeError, match="stand-in"):
        main([*args, "--base", "local_rf21_rf51", "--quiet"])
    settings = seen["settings"]
    assert (settings.base, settings.ensemble) == (members[0], members[1:])
