from dataclasses import replace

import numpy as np
import pytest
import torch

from core.config import AugmentConfig, PatchSamplingConfig
from core.train import data
from core.train.data import PatchBatches, RailMaskBatches, cache_dir, paste_cutouts, photometric

NO_AUGMENT = AugmentConfig(flip=0.0, colour=0.0, gamma=0.0, blur=0.0, noise=0.0, jpeg=0.0)


def test_batches_have_the_sub_crop_shape_and_types(striped_pools):
    batches = PatchBatches(striped_pools(), PatchSamplingConfig(sub_crop=32), AugmentConfig(), 5, 0)
    batch = batches(0)
    assert batch.images.shape == (5, 32, 32, 3) and batch.images.dtype == torch.uint8
    assert batch.target.shape == (5, 32, 32) and batch.loss_mask.dtype == torch.bool


def test_same_step_same_batch_and_steps_differ(striped_pools):
    batches = PatchBatches(striped_pools(), PatchSamplingConfig(sub_crop=32), AugmentConfig(), 4, 3)
    a, b, c = batches(7), batches(7), batches(8)
    assert torch.equal(a.images, b.images) and torch.equal(a.target, b.target)
    assert not torch.equal(a.images, c.images)


def test_positives_are_one_on_the_mask_and_negatives_zero(striped_pools):
    pools = striped_pools()
    sampling = PatchSamplingConfig(sub_crop=32, scale_jitter=0.0, negative_fraction=0.0)
    positive = PatchBatches(pools, sampling, NO_AUGMENT, 8, 0)(0)
    assert torch.equal(positive.target.bool(), positive.loss_mask)
    assert positive.loss_mask.any()
    negative_sampling = PatchSamplingConfig(sub_crop=32, scale_jitter=0.0, negative_fraction=1.0)
    negative = PatchBatches(pools, negative_sampling, NO_AUGMENT, 8, 0)(0)
    assert not negative.target.any() and negative.loss_mask.any()
    # Negative inputs are noise, not the striped crop.
    assert negative.images.float().std() > positive.images.float().std()


def test_negative_fraction_is_about_right(striped_pools):
    pools = striped_pools()
    sampling = PatchSamplingConfig(sub_crop=32, negative_fraction=0.5)
    batch = PatchBatches(pools, sampling, NO_AUGMENT, 200, 0)(0)
    positives = batch.target.flatten(1).any(dim=1).float().mean().item()
    assert 0.35 < positives < 0.65


def test_pasted_negatives_are_labelled_zero_inside_the_mask(striped_pools):
    pools = striped_pools()
    sampling = PatchSamplingConfig(
        sub_crop=32, negative_fraction=0.0, pasted_fraction=1.0, pasted_max=2, scale_jitter=0.0
    )
    batch = PatchBatches(pools, sampling, NO_AUGMENT, 16, 0)(0)
    zeros_in_mask = batch.loss_mask & (batch.target == 0)
    assert zeros_in_mask.any()
    # Labels are 0 only where pasted noise replaced the flat grey of the stripe pattern.
    flat = torch.from_numpy(pools.images[0, 0, 1]).int()
    differs = (batch.images.int() - flat).abs().sum(-1) > 0
    assert differs[zeros_in_mask].float().mean() > 0.9


def test_paste_cutouts_in_place_and_label_none():
    rng = np.random.default_rng(0)
    image = np.zeros((40, 40, 3), np.uint8)
    target = np.ones((40, 40), np.uint8)
    negatives = np.full((2, 40, 40, 3), 255, np.uint8)
    paste_cutouts(image, target, target.copy(), negatives, rng, 2, (0.2, 0.4), label=None)
    assert image.any() and target.all()
    paste_cutouts(image, target, target.copy(), negatives, rng, 1, (0.2, 0.4), label=0)
    assert not target.all()


def test_soft_cutouts_are_feathered_and_labelled_where_they_show():
    rng = np.random.default_rng(1)
    image = np.zeros((64, 64, 3), np.uint8)
    target = np.ones((64, 64), np.uint8)
    negatives = np.full((1, 64, 64, 3), 200, np.uint8)
    paste_cutouts(image, target, target.copy(), negatives, rng, 1, (0.4, 0.5), soft=1.0)
    values = np.unique(image[..., 0])
    # Feathered edge: grey levels between the ground (0) and the full cut-out, not two levels.
    assert len(values) > 5
    # Labelled 0 where the cut-out shows clearly; the faint outer halo keeps the rail label.
    assert (image[target == 0, 0] > 0).all()
    assert not target.all() and (image[target == 1, 0] < image[..., 0].max()).all()


def test_greyed_negatives_lose_colour_and_take_the_rails_brightness():
    rng = np.random.default_rng(0)
    image = np.zeros((16, 16, 3), np.uint8)
    image[..., 0] = 250  # saturated red, mean 83
    rails = np.full((50, 3), 140, np.uint8)
    out = data.greyed(image, rails, rng)
    spread = out.astype(int).max(axis=2) - out.astype(int).min(axis=2)
    assert spread.max() <= 0.3 * 250 + 1  # at most 30 % of the saturation is kept
    assert abs(out.mean() - 140) < abs(image.mean() - 140) * 0.5 + 1
    assert data.greyed(image, rails[:0], rng).mean() == pytest.approx(image.mean(), abs=1)


def test_labelled_obstacles_of_a_positives_folder_are_trained_as_not_railway(tmp_path):
    from core.io.images import write_png
    from core.train.data import PatchPools, _read_folder_crops

    image = np.full((32, 32, 3), 90, np.uint8)
    rails = np.zeros((32, 32), np.uint8)
    rails[:, 8:24] = 1
    obstacle = np.zeros((32, 32), np.uint8)
    obstacle[10:20, 0:32] = 1  # sticks out of the rails: only its on-rail part counts
    write_png(tmp_path / "a.png", image)
    write_png(tmp_path / "a_mask.png", rails)
    write_png(tmp_path / "a_obstacle.png", obstacle)
    write_png(tmp_path / "b.png", image)  # no obstacle mask: a plain positive
    write_png(tmp_path / "b_mask.png", rails)
    images, masks = _read_folder_crops(tmp_path, 32)
    assert images.shape == (2, 32, 32, 3)
    assert set(np.unique(masks[0])) == {0, 1, 2} and set(np.unique(masks[1])) == {0, 1}
    assert (masks[0][10:20, 8:24] == 2).all() and (masks[0][10:20, :8] == 0).all()
    pools = PatchPools(images[:1], masks[:1], images[:1], {"fake": True})
    sampling = PatchSamplingConfig(sub_crop=32, scale_jitter=0.0, negative_fraction=0.0)
    _, target, loss_mask = PatchBatches(pools, sampling, NO_AUGMENT, 1, 0).sample(
        np.random.default_rng(0)
    )
    assert np.array_equal(loss_mask, rails)
    assert np.array_equal(target, rails * (1 - obstacle))


def test_pasted_obstacles_are_not_railway_on_and_off_the_rails(tmp_path):
    from core.io.images import write_png
    from core.train.data import PatchPools, _read_folder_crops

    image = np.full((32, 32, 3), 90, np.uint8)
    rails = np.zeros((32, 32), np.uint8)
    rails[:, 8:24] = 1
    obstacle = np.zeros((32, 32), np.uint8)
    obstacle[10:20, 0:32] = 1  # a synthetic obstacle is "not railway" wherever it is
    write_png(tmp_path / "f.png", image)
    write_png(tmp_path / "f_mask.png", rails)
    write_png(tmp_path / "f_obstacle.png", obstacle)
    write_png(tmp_path / "c.png", image)  # a clean twin: not an object crop, skipped
    write_png(tmp_path / "c_mask.png", rails)
    images, masks = _read_folder_crops(tmp_path, 32, whole_obstacles=True)
    assert images.shape == (1, 32, 32, 3)
    assert (masks[0][10:20] == 2).all() and (masks[0][:10, 8:24] == 1).all()
    assert (masks[0][:10, :8] == 0).all()
    clean = np.full((1, 32, 32, 3), 200, np.uint8)
    pools = PatchPools(clean, rails[None], clean, {}, object_images=images, object_masks=masks)
    sampling = PatchSamplingConfig(sub_crop=32, scale_jitter=0.0, object_fraction=1.0)
    picked, target, loss_mask = PatchBatches(pools, sampling, NO_AUGMENT, 1, 0).sample(
        np.random.default_rng(0)
    )
    assert (picked == 90).all()  # always the object crop, whatever negative_fraction says
    assert np.array_equal(loss_mask, (rails | obstacle).astype(np.uint8))
    assert np.array_equal(target, rails * (1 - obstacle))
    none = PatchSamplingConfig(sub_crop=32, scale_jitter=0.0, negative_fraction=0.0)
    picked, _, _ = PatchBatches(pools, none, NO_AUGMENT, 1, 0).sample(np.random.default_rng(0))
    assert (picked == 200).all()  # object_fraction 0: never


def test_clean_only_reads_the_twins_of_an_object_folder(tmp_path):
    from core.config import PatchDataConfig
    from core.io.images import write_png
    from core.train.data import _read_folder_crops

    rails = np.zeros((32, 32), np.uint8)
    rails[:, 8:24] = 1
    write_png(tmp_path / "f.png", np.full((32, 32, 3), 90, np.uint8))
    write_png(tmp_path / "f_mask.png", rails)
    write_png(tmp_path / "f_obstacle.png", np.ones((32, 32), np.uint8))
    write_png(tmp_path / "c.png", np.full((32, 32, 3), 200, np.uint8))
    write_png(tmp_path / "c_mask.png", rails)
    images, masks = _read_folder_crops(tmp_path, 32, clean_only=True)
    assert images.shape == (1, 32, 32, 3) and (images == 200).all()
    assert np.array_equal(masks[0], rails)  # railway where the rails are, no obstacle label
    with pytest.raises(ValueError, match="object_twins"):
        PatchDataConfig(object_twins=True)  # no objects, so no twins


def test_obstacle_halo_relabels_only_nearby_rail():
    from core.train.data import PatchPools, with_obstacle_halo

    labels = np.zeros((1, 16, 16), np.uint8)
    labels[0, :, 4:12] = 1
    labels[0, 8, 8] = 2  # a one-pixel-thin obstacle
    halo = with_obstacle_halo(labels, 2)
    assert (halo[0, 6:11, 6:11] == 2).all() and (halo == 2).sum() == 25
    assert (halo[0, :, :4] == 0).all() and (labels[0, 6, 6] == 1)  # no loss stays; input kept
    pools = PatchPools(
        labels[..., None].repeat(3, -1),
        labels,
        labels[..., None].repeat(3, -1),
        {},
        object_images=labels[..., None].repeat(3, -1),
        object_masks=labels,
    )
    sampling = PatchSamplingConfig(
        sub_crop=16, scale_jitter=0.0, object_fraction=1.0, obstacle_halo=2
    )
    _, target, loss_mask = PatchBatches(pools, sampling, NO_AUGMENT, 1, 0).sample(
        np.random.default_rng(0)
    )
    assert ((target == 0) & (loss_mask == 1)).sum() == 25
    with pytest.raises(ValueError, match="obstacle_halo"):
        PatchSamplingConfig(obstacle_halo=-1)


def test_object_weight_weighs_only_the_obstacle_pixels():
    from core.train.data import PatchPools

    labels = np.zeros((1, 16, 16), np.uint8)
    labels[0, :, 4:12] = 1
    labels[0, 6:10, 6:10] = 2  # a 4x4 obstacle on the rails
    images = np.zeros((1, 16, 16, 3), np.uint8)
    pools = PatchPools(images, labels, images, {}, object_images=images, object_masks=labels)
    sampling = PatchSamplingConfig(
        sub_crop=16, scale_jitter=0.0, object_fraction=1.0, object_weight=4.0
    )
    batches = PatchBatches(pools, sampling, NO_AUGMENT, 2, 0)
    _, target, weight = batches.sample(np.random.default_rng(0))
    assert weight.dtype == np.float32
    assert (weight[labels[0] == 2] == 4.0).all() and (weight[labels[0] == 1] == 1.0).all()
    assert (weight[labels[0] == 0] == 0.0).all() and (target[labels[0] == 2] == 0).all()
    batch = batches(0)
    assert batch.loss_mask.dtype == torch.float32 and float(batch.loss_mask.sum()) == 2 * (
        16 * 8 - 16 + 16 * 4
    )
    with pytest.raises(ValueError, match="object_weight"):
        PatchSamplingConfig(object_weight=0.0)


def test_object_windows_keep_the_obstacle_in_view():
    from core.train.data import PatchPools

    masks = np.zeros((1, 128, 128), np.uint8)
    masks[0, :, 40:90] = 1
    masks[0, 100:110, 100:110] = 2  # a small obstacle in a corner, off the rails
    images = np.zeros((1, 128, 128, 3), np.uint8)
    pools = PatchPools(images, masks, images, {}, object_images=images, object_masks=masks)
    sampling = PatchSamplingConfig(sub_crop=32, object_fraction=1.0)
    batch = PatchBatches(pools, sampling, NO_AUGMENT, 20, 0)(0)
    assert (batch.loss_mask & (batch.target == 0)).flatten(1).any(dim=1).all()


def test_negative_kinds_limit_the_negatives_drawn():
    from core.train.data import PatchPools

    rails = np.ones((1, 32, 32), np.uint8)
    images = np.zeros((1, 32, 32, 3), np.uint8)
    negatives = np.stack([np.full((32, 32, 3), v, np.uint8) for v in (10, 20, 30)])
    pools = PatchPools(images, rails, negatives, {}, ("photos", "scenes", "photos"))
    sampling = PatchSamplingConfig(
        sub_crop=32, scale_jitter=0.0, negative_fraction=1.0, negative_kinds=("scenes",)
    )
    batch = PatchBatches(pools, sampling, NO_AUGMENT, 12, 0)(0)
    assert (batch.images == 20).all()
    with pytest.raises(ValueError, match="keep no negative"):
        PatchBatches(
            pools, PatchSamplingConfig(sub_crop=32, negative_kinds=("folder",)), NO_AUGMENT, 1, 0
        )


def test_object_bank_keeps_only_the_chosen_groups():
    from core.config import PatchDataConfig
    from core.train.data import object_bank

    bank = object_bank(PatchDataConfig(objects=10, objects_bank=40, objects_groups=("animals",)))
    assert set(bank.groups) == {"animals"} and len(bank) < 40
    with pytest.raises(ValueError, match="unknown"):
        PatchDataConfig(objects_groups=("robots",))
    with pytest.raises(ValueError, match="differ"):
        PatchDataConfig(objects=5, objects_seed=7, val_seed=7)
    with pytest.raises(ValueError, match="objects_per_frame"):
        PatchDataConfig(objects_per_frame=0)
    with pytest.raises(ValueError, match="negatives_kinds"):
        PatchDataConfig(negatives_kinds=("imagenet",))


def test_object_crops_pass_objects_per_frame_and_keep_the_older_cache_key(tmp_path, monkeypatch):
    from core.config import PatchDataConfig

    written = []

    def fake_write_fishy(out_dir, n, seed, **options):
        written.append((n, options["obstacles_per_frame"]))
        out_dir.mkdir(parents=True)

    monkeypatch.setattr("core.data.synth.write_fishy", fake_write_fishy)
    one = data._object_crops(PatchDataConfig(objects=3, objects_bank=2), tmp_path, None)
    two = data._object_crops(
        PatchDataConfig(objects=3, objects_bank=2, objects_per_frame=2), tmp_path, None
    )
    assert written == [(3, 1), (3, 2)] and one != two
    # One per frame hashes as before the option existed, so those caches are still found.
    older_key = {"objects": 3, "objects_seed": 3000, "objects_bank": 2, "objects_groups": []}
    assert one.parent == cache_dir("patchobjects", {**older_key, "crop_size": 224}, tmp_path)


def test_negatives_kinds_enter_the_cache_key_only_when_set():
    from core.config import PatchDataConfig

    plain = data._patch_data_key(PatchDataConfig())
    assert "negatives_kinds" not in plain  # caches made before the option keep their hash
    kinds = data._patch_data_key(PatchDataConfig(negatives_kinds=("procedural",)))
    assert kinds == {**plain, "negatives_kinds": ["procedural"]}


def test_photometric_is_deterministic_and_keeps_shape():
    image = np.random.default_rng(1).integers(0, 256, (24, 24, 3), dtype=np.uint8)
    config = AugmentConfig(blur=1.0, noise=1.0, jpeg=1.0)
    a = photometric(image, np.random.default_rng(5), config)
    b = photometric(image, np.random.default_rng(5), config)
    assert a.shape == image.shape and a.dtype == np.uint8 and np.array_equal(a, b)
    assert not np.array_equal(a, image)


def test_sub_crop_larger_than_crops_is_refused(striped_pools):
    with pytest.raises(ValueError, match="exceeds"):
        PatchBatches(striped_pools(size=64), PatchSamplingConfig(sub_crop=96), NO_AUGMENT, 2, 0)


def test_cache_dir_depends_on_the_description(tmp_path):
    a = cache_dir("patchclass", {"crops": 1}, tmp_path)
    assert a == cache_dir("patchclass", {"crops": 1}, tmp_path)
    assert a != cache_dir("patchclass", {"crops": 2}, tmp_path)
    assert a.parent == tmp_path


def test_railmask_batches_supervise_every_pixel_and_keep_obstacles_as_rail(frame_pool):
    pool = frame_pool()
    batches = RailMaskBatches(pool, NO_AUGMENT, 4, 0, obstacle_fraction=1.0)
    batch = batches(0)
    assert batch.images.shape == (4, 36, 64, 3) and batch.loss_mask.all()
    expected = torch.from_numpy(pool.masks[0]).to(batch.target.dtype)
    assert all(torch.equal(target, expected) for target in batch.target)
    # Cut-outs were pasted (the frames are two flat greys) but stay labelled as rail.
    assert not torch.equal(batch.images, torch.from_numpy(pool.images[:4]))


def test_prepare_patch_pools_uses_the_cache(tmp_path, monkeypatch):
    calls = []

    def fake_write_world_crops(out_dir, n, seed, *, out=224, max_per_frame=4, workers=1):
        from core.io.images import write_png

        calls.append(n)
        for i in range(n):
            image = np.full((out, out, 3), 10 * i, np.uint8)
            mask = np.zeros((out, out), np.uint8)
            mask[:, out // 3 :] = 1
            write_png(out_dir / f"crop{i}.png", image)
            write_png(out_dir / f"crop{i}_mask.png", mask)
        return []

    def fake_negative_set(seed, n, *, size=224, image_folder=None, kinds=(), workers=1):
        images = np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)
        return images, ["photos"] * (n - 1) + ["scenes"]

    import sys
    import types

    synth = types.ModuleType("core.data.synth")
    synth.write_world_crops = fake_write_world_crops
    negatives = types.ModuleType("core.world.negatives")
    negatives.negative_set = fake_negative_set
    monkeypatch.setitem(sys.modules, "core.data.synth", synth)
    monkeypatch.setitem(sys.modules, "core.world.negatives", negatives)
    from core.config import PatchDataConfig

    config = PatchDataConfig(crops=3, negatives=2, crop_size=32)
    pools = data.prepare_patch_pools(config, root=tmp_path)
    again = data.prepare_patch_pools(config, root=tmp_path)
    assert calls == [3]
    assert pools.images.shape == (3, 32, 32, 3) and pools.negatives.shape == (2, 32, 32, 3)
    assert np.array_equal(pools.negatives, again.negatives)
    assert again.negative_sources == ("photos", "scenes")
    assert pools.description["negative_sources"] == {"photos": 1, "scenes": 1}

    def fake_write_fishy(out_dir, n, seed, **options):
        from core.io.images import write_png

        rails = np.zeros((32, 32), np.uint8)
        rails[:, 8:24] = 1
        for i in range(n):
            write_png(out_dir / f"f{i}.png", np.full((32, 32, 3), 90, np.uint8))
            write_png(out_dir / f"f{i}_mask.png", rails)
            write_png(out_dir / f"f{i}_obstacle.png", rails)
            write_png(out_dir / f"c{i}.png", np.full((32, 32, 3), 200, np.uint8))
            write_png(out_dir / f"c{i}_mask.png", rails)

    synth.write_fishy = fake_write_fishy
    with_twins = PatchDataConfig(
        crops=3, negatives=2, crop_size=32, objects=2, objects_bank=2, object_twins=True
    )
    pools = data.prepare_patch_pools(with_twins, root=tmp_path)
    assert calls == [3]  # the positives' cache is shared: the twins come from the object folder
    assert pools.object_images.shape == (2, 32, 32, 3) and (pools.object_images == 90).all()
    assert pools.images.shape == (5, 32, 32, 3) and (pools.images[3:] == 200).all()
    assert set(np.unique(pools.masks[3:])) == {0, 1}
    assert pools.description["object_twins"] == "2 clean twins of the object crops"


def _colour_spread(images):
    """Std over samples of the mean R/B ratio: how far white balance moves."""
    ratios = [
        img[..., 0].astype(float).mean() / (img[..., 2].astype(float).mean() + 1) for img in images
    ]
    return float(np.std(ratios))


def test_colour_constancy_options_off_draw_nothing():
    image = np.random.default_rng(2).integers(0, 256, (24, 24, 3), dtype=np.uint8)
    plain = AugmentConfig()
    off = AugmentConfig(white_balance=0.0, hue=0.0, greyscale=0.0, motion_blur=0.0, resample=0.0)
    a = photometric(image, np.random.default_rng(9), plain)
    b = photometric(image, np.random.default_rng(9), off)
    assert np.array_equal(a, b)


def test_white_balance_augmentation_casts_colours():
    grey = np.full((16, 16, 3), 120, np.uint8)
    config = replace(NO_AUGMENT, white_balance=1.0, white_balance_strength=0.3)
    outs = [photometric(grey, np.random.default_rng(i), config) for i in range(50)]
    assert _colour_spread(outs) > 0.08
    assert (
        _colour_spread([photometric(grey, np.random.default_rng(i), NO_AUGMENT) for i in range(5)])
        == 0
    )
    a = photometric(grey, np.random.default_rng(3), config)
    assert np.array_equal(a, photometric(grey, np.random.default_rng(3), config))


def test_greyscale_and_hue_augmentation():
    image = np.random.default_rng(4).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    grey = photometric(image, np.random.default_rng(0), replace(NO_AUGMENT, greyscale=1.0))
    assert np.array_equal(grey[..., 0], grey[..., 2])
    hued = photometric(image, np.random.default_rng(0), replace(NO_AUGMENT, hue=1.0, hue_deg=90.0))
    assert np.abs(hued.astype(int) - image).mean() > 5


def _laplacian_var(image):
    import cv2

    return float(cv2.Laplacian(image.mean(axis=2), cv2.CV_64F).var())


def test_softness_augmentations_lower_the_laplacian_variance():
    image = np.random.default_rng(5).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    sharp = _laplacian_var(image)
    for config in (
        replace(NO_AUGMENT, motion_blur=1.0),
        replace(NO_AUGMENT, resample=1.0),
        replace(NO_AUGMENT, blur=1.0, blur_max=3.0),
    ):
        out = photometric(image, np.random.default_rng(1), config)
        assert out.shape == image.shape and out.dtype == np.uint8
        assert _laplacian_var(out) < 0.5 * sharp


@pytest.mark.parametrize(
    "field, value",
    [("white_balance", 1.5), ("hue_deg", 200.0), ("blur_max", 0.1), ("motion_max", 2)],
)
def test_bad_colour_options_are_refused(field, value):
    with pytest.raises(ValueError, match=f"augment.{field}"):
        AugmentConfig(**{field: value})


def test_shadow_band_gain_darkens_the_band_only():
    from core.train.data import shadow_band_gain

    gain = shadow_band_gain(21, 21, [(0.0, 0.0, 5.0, 0.0, 0.4)])  # a vertical band, 5 px wide
    assert gain.shape == (21, 21) and gain.dtype == np.float32
    assert np.allclose(gain[:, 8:13], 0.4) and np.allclose(gain[:, :8], 1.0)
    assert np.allclose(gain[:, 13:], 1.0)
    soft = shadow_band_gain(21, 21, [(90.0, 0.0, 5.0, 4.0, 0.4)])  # horizontal, soft edge
    assert np.allclose(soft[10], 0.4) and np.allclose(soft[0], 1.0)
    assert 0.4 < soft[13, 0] < 1.0  # the half-shadow between
    crossed = shadow_band_gain(21, 21, [(0.0, 0.0, 5.0, 0.0, 0.5), (90.0, 0.0, 5.0, 0.0, 0.5)])
    assert np.isclose(crossed[10, 10], 0.25)  # overlapping shadows multiply
    with pytest.raises(ValueError, match="shadow band"):
        shadow_band_gain(8, 8, [(0.0, 0.0, 2.0, 0.0, 0.0)])


def test_random_shadow_bands_are_seeded_and_in_range():
    from core.train.data import random_shadow_bands

    first = random_shadow_bands(np.random.default_rng(3), 64, 96, 0.6)
    assert first == random_shadow_bands(np.random.default_rng(3), 64, 96, 0.6)
    assert 1 <= len(first) <= 3
    for _, offset, width, penumbra, gain in first:
        assert abs(offset) <= 48 and 0.03 * 96 <= width <= 0.4 * 96
        assert 0.5 <= penumbra <= max(0.5, width / 4) and 0.4 <= gain <= 0.85
    with pytest.raises(ValueError, match="max_depth"):
        random_shadow_bands(np.random.default_rng(0), 8, 8, 1.0)


def test_shadow_augmentation_only_darkens_and_draws_nothing_when_off():
    image = np.full((48, 48, 3), 160, np.uint8)
    plain = AugmentConfig(flip=0, colour=0, gamma=0, blur=0, noise=0, jpeg=0)
    shaded = photometric(image, np.random.default_rng(0), replace(plain, shadow=1.0))
    assert (shaded <= 160).all() and (shaded < 120).any() and (shaded == 160).any()
    rng, reference = np.random.default_rng(0), np.random.default_rng(0)
    assert np.array_equal(photometric(image, rng, plain), image)
    reference.random(3)  # the blur, noise and JPEG coins, drawn whatever their probability
    assert rng.random() == reference.random()  # shadow 0 draws nothing
    with pytest.raises(ValueError, match="shadow_depth"):
        AugmentConfig(shadow_depth=1.0)


def test_random_convolution_is_seeded_and_keeps_the_mean_and_range():
    from core.train.data import random_convolution

    image = np.random.default_rng(6).integers(0, 256, (32, 32, 3)).astype(np.float32)
    out = random_convolution(image, np.random.default_rng(1), (1, 3, 5))
    assert out.shape == image.shape and out.dtype == np.float32
    assert np.array_equal(out, random_convolution(image, np.random.default_rng(1), (1, 3, 5)))
    # Re-standardised to the input's statistics, then mixed with it: the mean is kept and the
    # spread cannot grow (std of a convex mix <= the mix of the stds, which are equal).
    assert np.isclose(out.mean(), image.mean(), atol=1e-2)
    assert out.std() <= image.std() * (1 + 1e-4)
    outs = [random_convolution(image, np.random.default_rng(i), (3,)) for i in range(8)]
    assert min(np.abs(o - image).mean() for o in outs) > 1.0  # it changes the image


def test_random_convolution_with_k_1_mixes_colours_pixel_by_pixel():
    from core.train.data import random_convolution

    image = np.zeros((12, 12, 3), np.float32)
    image[:, :6] = (200.0, 120.0, 40.0)  # an orange half and a blue half
    image[:, 6:] = (30.0, 90.0, 210.0)
    outs = [random_convolution(image, np.random.default_rng(i), (1,)) for i in range(10)]
    for out in outs:  # a point-wise colour map: each half stays one colour, the edge stays put
        assert np.allclose(out[:, :6], out[0, 0], atol=1e-3)
        assert np.allclose(out[:, 6:], out[0, 11], atol=1e-3)
    left = np.stack([o[0, 0] for o in outs])
    assert (left.std(axis=0) > 5).all()  # and the colour itself is redrawn


def test_random_convolution_redraws_texture_only_within_its_kernel():
    from core.train.data import random_convolution

    image = np.full((21, 21, 3), 100.0, np.float32)
    image[10, 10] = 250.0  # one bright dot on flat grey
    out = random_convolution(image, np.random.default_rng(3), (5,))
    far = np.ones((21, 21), bool)
    far[8:13, 8:13] = False  # a 5 x 5 kernel reaches 2 px from the dot
    assert np.allclose(out[far], out[0, 0], atol=1e-3)  # flat ground stays flat
    assert np.abs(out[8:13, 8:13] - out[0, 0]).max() > 1.0


def test_random_conv_augmentation_draws_nothing_when_off_and_checks_its_kernels():
    image = np.random.default_rng(7).integers(0, 256, (24, 24, 3), dtype=np.uint8)
    on = replace(NO_AUGMENT, random_conv=1.0)
    assert not np.array_equal(photometric(image, np.random.default_rng(0), on), image)
    rng, reference = np.random.default_rng(9), np.random.default_rng(9)
    assert np.array_equal(photometric(image, rng, NO_AUGMENT), image)
    reference.random(3)  # the blur, noise and JPEG coins, drawn whatever their probability
    assert rng.random() == reference.random()  # random_conv 0 draws nothing: old streams kept
    for kernels in ((), (2,), (11,)):
        with pytest.raises(ValueError, match="random_conv_kernels"):
            AugmentConfig(random_conv_kernels=kernels)
    with pytest.raises(ValueError, match="augment.random_conv"):
        AugmentConfig(random_conv=1.5)
