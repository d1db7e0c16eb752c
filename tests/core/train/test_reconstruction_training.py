"""The auto-encoder step, its batches and PatchDiff's paired samples, on tiny visible data."""

import numpy as np
import pytest
import torch

from core.config import (
    AugmentConfig,
    PatchSamplingConfig,
    ReconstructionLossConfig,
    ReconstructionSamplingConfig,
)
from core.models import create_model
from core.train.data import (
    PatchBatches,
    ReconstructionBatch,
    ReconstructionBatches,
    photometric_pair,
)
from core.train.steps import ReconstructionStep, make_optimizer

NO_AUGMENT = AugmentConfig(flip=0, colour=0, gamma=0, blur=0, noise=0, jpeg=0)


def _batch(size: int = 32, n: int = 2) -> ReconstructionBatch:
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
    rails = np.zeros((n, size, size), np.uint8)
    rails[:, :, size // 4 : 3 * size // 4] = 1
    return ReconstructionBatch(torch.from_numpy(images), torch.from_numpy(rails))


def _step(loss: ReconstructionLossConfig, precision: str = "float32") -> ReconstructionStep:
    torch.manual_seed(0)
    ae = create_model("autoencoder", width=4, code_channels=2)
    critic = create_model("discriminator", width=4) if loss.gan else None
    return ReconstructionStep(
        ae,
        make_optimizer(ae.parameters(), "adamw", lr=1e-3),
        loss,
        discriminator=critic,
        discriminator_optimizer=None
        if critic is None
        else make_optimizer(critic.parameters(), "adamw", lr=1e-3),
        precision=precision,
    )


def _snapshot(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _changed(before: list[torch.Tensor], module: torch.nn.Module) -> bool:
    return all(not torch.equal(b, p) for b, p in zip(before, module.parameters(), strict=True))


def test_one_gan_step_updates_generator_and_discriminator():
    step = _step(ReconstructionLossConfig(mse=1.0, gan=0.5))
    g_before, d_before = _snapshot(step.autoencoder), _snapshot(step.discriminator)
    metrics = step(_batch())
    # Every weight tensor of both networks moved (Adam moves each by about lr on a first step).
    assert _changed(g_before, step.autoencoder) and _changed(d_before, step.discriminator)
    assert set(metrics) >= {"loss", "mse", "adv", "d_loss", "d_real", "d_fake", "l1_rgb"}
    assert metrics["loss"] == pytest.approx(metrics["mse"] + metrics["adv"], rel=1e-5)
    # The generator's backward must not leave stale gradients on the discriminator.
    assert all(p.grad is None for p in step.discriminator.parameters())
    assert set(step.model) == {"autoencoder", "discriminator"} and len(step.optimizers) == 2


def test_a_step_without_gan_has_no_discriminator_and_reports_each_term():
    step = _step(ReconstructionLossConfig(mse=1.0, ssim=1.0, emd=1.0, mi=0.5, hist_bins=16))
    metrics = step(_batch())
    assert set(step.model) == {"autoencoder"} and len(step.optimizers) == 1
    total = metrics["mse"] + metrics["ssim"] + metrics["emd"] + metrics["mi"]
    assert metrics["loss"] == pytest.approx(total, rel=1e-5)
    with pytest.raises(ValueError, match="discriminator"):
        ReconstructionStep(step.autoencoder, step.optimizer, ReconstructionLossConfig(gan=1.0))


def test_mse_steps_on_a_fixed_batch_reduce_the_loss():
    step = _step(ReconstructionLossConfig(mse=1.0))
    batch = _batch()
    first = step(batch)["loss"]
    for _ in range(15):
        last = step(batch)["loss"]
    assert last < first


def test_a_bfloat16_step_computes_the_float32_losses_to_bfloat16_accuracy():
    # The losses are computed on float32 outputs, so the first step's terms (taken before any
    # update, from the same initial weights) differ only by the forward pass's rounding.
    loss = ReconstructionLossConfig(mse=1.0, ssim=1.0, gan=0.5, emd=1.0, mi=0.5, hist_bins=16)
    full, half = _step(loss, "float32"), _step(loss, "bfloat16")
    assert (full.precision, half.precision) == ("float32", "bfloat16")
    expected, got = full(_batch()), half(_batch())
    for name in ("mse", "ssim", "adv", "emd", "mi", "d_loss"):
        assert np.isfinite(got[name]) and got[name] == pytest.approx(expected[name], rel=0.05)
    assert all(p.dtype == torch.float32 for p in half.model.parameters())


def test_a_step_refuses_an_unknown_precision():
    with pytest.raises(ValueError, match="precision"):
        _step(ReconstructionLossConfig(mse=1.0), "float16")


def test_reconstruction_batches_are_deterministic_windows_with_rails(striped_pools):
    pools = striped_pools()
    sampling = ReconstructionSamplingConfig(sub_crop=32, scale_jitter=0.1)
    batches = ReconstructionBatches(pools.images, pools.masks, sampling, NO_AUGMENT, 4, seed=1)
    a, b = batches(3), batches(3)
    assert a.images.shape == (4, 32, 32, 3) and a.rail_mask.shape == (4, 32, 32)
    assert torch.equal(a.images, b.images) and not torch.equal(a.images, batches(4).images)
    assert set(np.unique(a.rail_mask.numpy())) <= {0, 1}
    with pytest.raises(ValueError):
        ReconstructionBatches(
            pools.images, pools.masks, ReconstructionSamplingConfig(sub_crop=128), NO_AUGMENT, 4, 0
        )


def test_photometric_pair_applies_one_draw_to_both_halves():
    image = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    pair = np.concatenate([image, image], axis=-1)
    config = AugmentConfig(
        flip=0, colour=0.5, gamma=0.5, blur=0, noise=0, jpeg=0, white_balance=1.0, hue=1.0
    )
    out = photometric_pair(pair, np.random.default_rng(5), config)
    assert out.shape == (16, 16, 6)
    assert not np.array_equal(out[..., :3], image)  # jittered...
    assert np.array_equal(out[..., :3], out[..., 3:])  # ...alike


def test_patchdiff_negatives_pair_a_non_railway_image_with_the_crops_reconstruction(striped_pools):
    pools = striped_pools()
    reconstruction = np.full_like(pools.images, 7)  # a recognisable "reconstruction"
    paired = type(pools)(
        images=np.concatenate([pools.images, reconstruction], axis=-1),
        masks=pools.masks,
        negatives=pools.negatives,
        description={},
    )
    sampling = PatchSamplingConfig(sub_crop=32, scale_jitter=0.0, negative_fraction=1.0)
    batch = PatchBatches(paired, sampling, NO_AUGMENT, 6, seed=0)(0)
    assert batch.images.shape == (6, 32, 32, 6)
    images = batch.images.numpy()
    assert (images[..., 3:] == 7).all()  # the reconstruction half is the crop's
    assert not (images[..., :3] == 7).all()  # the image half is a negative
    assert int(batch.target.sum()) == 0 and bool(batch.loss_mask.any())
    positives = PatchBatches(
        paired, PatchSamplingConfig(sub_crop=32, negative_fraction=0.0), NO_AUGMENT, 4, 0
    )(0)
    assert (positives.images.numpy()[..., 3:] == 7).all() and int(positives.target.sum()) > 0
    with pytest.raises(ValueError, match="pasted_fraction"):
        PatchBatches(
            paired, PatchSamplingConfig(sub_crop=32, pasted_fraction=0.5), NO_AUGMENT, 2, 0
        )


def test_a_patchdiff_started_from_local_weights_computes_the_local_map():
    from core.io.weights import load_weights
    from core.models import preprocess
    from core.train.run import init_from_local

    diff = create_model("patchclass_k21", in_channels=6).eval()
    init_from_local(diff, "local_rf21")
    local = load_weights("local_rf21").model
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (1, 32, 32, 3), dtype=np.uint8)
    reconstruction = rng.integers(0, 256, (1, 32, 32, 3), dtype=np.uint8)  # ignored at first
    with torch.no_grad():
        expected = local(preprocess(image))
        got = diff(preprocess(np.concatenate([image, reconstruction], axis=-1)))
    assert torch.equal(expected, got)
    with pytest.raises(ValueError, match="not the same network"):
        init_from_local(create_model("patchclass_k29", in_channels=6), "local_rf21")
    chroma = create_model("patchclass_k21", in_channels=6, colour_input="log_chroma")
    with pytest.raises(ValueError, match="colour_input 'rgb'"):
        init_from_local(chroma, "local_rf21")
