"""One step class per training method; each owns forward, loss, backward and the optimiser step.

`core.train.loop.fit` calls ``step(batch) -> dict[str, float]`` and checkpoints ``step.model``
and ``step.optimizers``; nothing else about the method leaks into the loop.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import torch
from torch import nn

from core.losses.anchor import l2sp_penalty
from core.losses.masked import masked_cross_entropy
from core.models.preprocess import preprocess


def native_bfloat16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """True when the CPU computes bfloat16 natively (AMX or AVX512-BF16; read from Linux's cpuinfo).

    Without them, oneDNN emulates bfloat16 and autocast is several times *slower* than float32
    (PatchClass K_p 21, batch 24 x 96 px, 2 AVX2 cores: 6.9 s against 0.85 s per step).
    """
    try:
        with open(cpuinfo, encoding="utf-8") as lines:
            for line in lines:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool(flags & {"amx_bf16", "avx512_bf16"})
    except OSError:
        pass
    return False


def resolve_precision(precision: str) -> str:
    """``train.precision`` -> the precision a step runs at: "auto" picks bfloat16 where native."""
    if precision == "auto":
        return "bfloat16" if native_bfloat16() else "float32"
    if precision not in ("float32", "bfloat16"):
        raise ValueError(f"precision must be float32, bfloat16 or auto, got {precision!r}")
    return precision


def make_optimizer(
    params: Iterable[nn.Parameter],
    name: str = "sgd",
    *,
    lr: float = 0.1,
    momentum: float = 0.9,
    weight_decay: float = 1e-4,
) -> torch.optim.Optimizer:
    """The seed's SGD (lr 0.1, momentum 0.9, wd 1e-4; spec §4.3) or AdamW (momentum = beta1).

    Raises:
        ValueError: unknown optimiser name.
    """
    params = list(params)
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr, momentum=momentum, weight_decay=weight_decay)
    if name == "adamw":
        return torch.optim.AdamW(params, lr=lr, betas=(momentum, 0.999), weight_decay=weight_decay)
    raise ValueError(f"unknown optimizer {name!r}; use sgd or adamw")


class MaskedSegmentationStep:
    """Masked 2-class cross-entropy on a `core.train.data.SegmentationBatch`.

    Shapes (of the batch):
        images: (B, H, W, 3) uint8; target: (B, H, W) uint8 {0, 1}; loss_mask: (B, H, W) bool.

    With ``anchor`` α > 0 the optimised loss is CE + α · `l2sp_penalty` toward the weights the
    model has when the step is built (fine-tuning: the ``train.init_weights`` it started from);
    the reported ``loss`` stays the CE, the penalty is reported as ``anchor_penalty``.
    """

    def __init__(
        self,
        model: nn.Module,
        optimizer: torch.optim.Optimizer,
        *,
        channels_last: bool = False,
        precision: str = "float32",
        anchor: float = 0.0,
    ) -> None:
        if anchor < 0:
            raise ValueError(f"anchor must be >= 0, got {anchor}")
        self.model = model
        self.precision = resolve_precision(precision)
        self.optimizer = optimizer
        self.optimizers = [optimizer]
        self.channels_last = channels_last
        self.anchor = float(anchor)
        # Taken before `fit` restores a checkpoint, so a resumed run keeps its starting point.
        self.anchor_weights = (
            [p.detach().clone() for p in model.parameters()] if self.anchor else None
        )
        if channels_last:
            self.model.to(memory_format=torch.channels_last)

    def forward_loss(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        x = preprocess(batch.images)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast(
            x.device.type, dtype=torch.bfloat16, enabled=self.precision == "bfloat16"
        ):
            logits = self.model(x)
        logits = logits.float()
        return logits, masked_cross_entropy(logits, batch.target, batch.loss_mask)

    def __call__(self, batch) -> dict[str, float]:
        logits, loss = self.forward_loss(batch)
        objective = loss
        if self.anchor_weights is not None:
            penalty = l2sp_penalty(self.model.parameters(), self.anchor_weights)
            objective = loss + self.anchor * penalty
        self.optimizer.zero_grad(set_to_none=True)
        objective.backward()
        self.optimizer.step()
        with torch.no_grad():
            metrics = {"loss": float(loss)}
            if self.anchor_weights is not None:
                metrics["anchor_penalty"] = float(penalty)
            metrics.update(self.batch_metrics(logits.detach(), batch))
        return metrics

    def batch_metrics(self, logits: torch.Tensor, batch) -> dict[str, float]:
        predicted = logits.argmax(dim=1)
        mask = batch.loss_mask.bool()
        correct = (predicted == batch.target.long()) & mask
        return {"accuracy": float(correct.sum()) / max(1, int(mask.sum()))}


class PatchClassStep(MaskedSegmentationStep):
    """PatchClass (seed §4.2): CE only on rail-mask pixels; positives 1, negatives 0.

    Reports the masked accuracy over the batch and separately the fraction of supervised
    "not railway" pixels called anomalous (``recall_0``), the quantity detection relies on.
    """

    def batch_metrics(self, logits: torch.Tensor, batch) -> dict[str, float]:
        metrics = super().batch_metrics(logits, batch)
        negative = batch.loss_mask.bool() & (batch.target == 0)
        hits = (logits.argmax(dim=1) == 0) & negative
        metrics["recall_0"] = float(hits.sum()) / max(1, int(negative.sum()))
        return metrics


class RailMaskStep(MaskedSegmentationStep):
    """Rail-mask proposer: every pixel supervised (loss_mask all true); reports rail IoU."""

    def batch_metrics(self, logits: torch.Tensor, batch) -> dict[str, float]:
        metrics = super().batch_metrics(logits, batch)
        predicted = logits.argmax(dim=1) == 1
        target = batch.target.bool()
        union = int((predicted | target).sum())
        metrics["iou"] = float((predicted & target).sum()) / union if union else 1.0
        return metrics


def time_train_steps(
    model_name: str = "patchclass_k21",
    *,
    batch_size: int = 24,
    side: int = 64,
    precision: str = "auto",
    repeats: int = 10,
    warmup: int = 2,
    seed: int = 0,
) -> dict[str, float | int | str]:
    """Median wall time of one training step of a registry model, the step its recipes run.

    Masked-CE nets (PatchClass, PatchDiff, the rail-mask proposer): forward, masked CE,
    backward, the seed's SGD (`PatchClassStep`). The auto-encoder: forward, MSE, backward, AdamW
    (`mse_reconstruction_step`, the ``ae_mse`` recipe's step). The batch is
    random (uint8 images, random targets, every pixel in the loss), so the figure is the network's
    cost alone; sampling and augmentation come on top in a real run. Uses torch's current thread
    setting and leaves torch's global random state as it was.

    Returns:
        model, step ("patchclass" or "reconstruction"), batch_size, side_px, precision (resolved),
        repeats, step_median_s, step_min_s, images_per_s.
    """
    import statistics
    import time

    import numpy as np

    from core.models import create_model
    from core.models.autoencoder import AutoEncoder
    from core.train.data import ReconstructionBatch, SegmentationBatch

    if batch_size < 1 or side < 8 or repeats < 1 or warmup < 0:
        raise ValueError("need batch_size >= 1, side >= 8, repeats >= 1 and warmup >= 0")
    rng = np.random.default_rng(seed)
    images = torch.from_numpy(rng.integers(0, 256, (batch_size, side, side, 3), dtype=np.uint8))
    targets = torch.from_numpy(rng.integers(0, 2, (batch_size, side, side), dtype=np.uint8))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = create_model(model_name).train()
        if isinstance(model, AutoEncoder):
            kind = "reconstruction"
            step = mse_reconstruction_step(model, precision=precision)
            batch = ReconstructionBatch(images=images, rail_mask=targets)
        else:
            kind = "patchclass"
            step = PatchClassStep(model, make_optimizer(model.parameters()), precision=precision)
            loss_mask = torch.ones((batch_size, side, side), dtype=torch.bool)
            batch = SegmentationBatch(images=images, target=targets, loss_mask=loss_mask)
        times = []
        for i in range(warmup + repeats):
            start = time.perf_counter()
            step(batch)
            if i >= warmup:
                times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {
        "model": model_name,
        "step": kind,
        "batch_size": batch_size,
        "side_px": side,
        "precision": step.precision,
        "repeats": repeats,
        "step_median_s": median,
        "step_min_s": min(times),
        "images_per_s": batch_size / median,
    }


class ReconstructionStep:
    """One auto-encoder update on a `core.train.data.ReconstructionBatch` (seed spec §5.3).

    With a GAN term, the conditional discriminator is updated first on the real batch and on the
    (detached) reconstruction, then the generator on the weighted sum of its terms against the
    updated discriminator. Unlike the seed, one generator forward serves both updates (the seed ran
    two, updating the BN statistics twice per step).

    ``model`` is a ``ModuleDict`` holding ``autoencoder`` (and ``discriminator``), so the loop's
    checkpoint holds both; the weights file keeps the auto-encoder only.

    Args:
        autoencoder: normalised RGB -> tanh RGB.
        optimizer: the auto-encoder's.
        loss: a `core.config.ReconstructionLossConfig` (weights and GAN settings).
        discriminator: needed when ``loss.gan > 0``.
        discriminator_optimizer: its optimiser.
        precision: "float32", "bfloat16" or "auto" (`resolve_precision`): bfloat16 autocast for the
            networks' forward passes; every loss is computed on their outputs cast to float32.

    The histogram losses' pixel subsets come from torch's global generator, which the loop seeds
    and checkpoints, so a resumed run draws what an uninterrupted one would.

    Shapes (of the batch):
        images: (B, s, s, 3) uint8; rail_mask: (B, s, s) uint8 {0, 1}.
    """

    def __init__(
        self,
        autoencoder: nn.Module,
        optimizer: torch.optim.Optimizer,
        loss,
        *,
        discriminator: nn.Module | None = None,
        discriminator_optimizer: torch.optim.Optimizer | None = None,
        precision: str = "float32",
    ) -> None:
        if loss.gan > 0 and (discriminator is None or discriminator_optimizer is None):
            raise ValueError("a GAN loss needs a discriminator and its optimiser")
        modules = {"autoencoder": autoencoder}
        self.optimizers = [optimizer]
        if loss.gan > 0:
            modules["discriminator"] = discriminator
            self.optimizers.append(discriminator_optimizer)
        self.model = nn.ModuleDict(modules)
        self.autoencoder = autoencoder
        self.discriminator = discriminator if loss.gan > 0 else None
        self.optimizer = optimizer
        self.discriminator_optimizer = discriminator_optimizer
        self.loss = loss
        self.precision = resolve_precision(precision)

    def _forward(self, network: nn.Module, x: torch.Tensor) -> torch.Tensor:
        """`network(x)` under the step's precision, returned as float32 for the losses."""
        with torch.autocast(
            x.device.type, dtype=torch.bfloat16, enabled=self.precision == "bfloat16"
        ):
            return network(x).float()

    def _critic(self, image: torch.Tensor, rail_mask: torch.Tensor) -> torch.Tensor:
        """The discriminator's logits for `image` (+ the rail mask when conditional)."""
        if self.loss.conditional:
            image = torch.cat([image, rail_mask[:, None].float()], dim=1)
        return self._forward(self.discriminator, image)

    def __call__(self, batch) -> dict[str, float]:
        from core.losses.reconstruction import (
            discriminator_loss,
            emd_loss,
            generator_adversarial_loss,
            mse_loss,
            mutual_information_loss,
            ssim_loss,
        )

        weights = self.loss
        x = preprocess(batch.images)
        target = batch.images.permute(0, 3, 1, 2).float() / 127.5 - 1.0  # [-1, 1], tanh space
        output = self._forward(self.autoencoder, x)
        metrics: dict[str, float] = {}
        if self.discriminator is not None:
            real = self._critic(target, batch.rail_mask)
            fake = self._critic(output.detach(), batch.rail_mask)
            d_loss = weights.gan * discriminator_loss(real, fake, real_label=weights.real_label)
            self.discriminator_optimizer.zero_grad(set_to_none=True)
            d_loss.backward()
            self.discriminator_optimizer.step()
            metrics["d_loss"] = float(d_loss.detach())
            metrics["d_real"] = float(torch.sigmoid(real.detach()).mean())
            metrics["d_fake"] = float(torch.sigmoid(fake.detach()).mean())
        pixels = weights.hist_pixels or None
        terms: dict[str, torch.Tensor] = {}
        if weights.mse:
            terms["mse"] = weights.mse * mse_loss(output, target)
        if weights.ssim:
            terms["ssim"] = weights.ssim * ssim_loss(output, target)
        if self.discriminator is not None:
            fooled = self._critic(output, batch.rail_mask)
            terms["adv"] = weights.gan * generator_adversarial_loss(fooled)
        if weights.emd:
            terms["emd"] = weights.emd * emd_loss(
                output, target, bins=weights.hist_bins, max_pixels=pixels
            )
        if weights.mi:
            terms["mi"] = weights.mi * mutual_information_loss(
                output, target, bins=weights.hist_bins, max_pixels=pixels
            )
        loss = sum(terms.values())
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.discriminator is not None:
            # The generator's backward also filled the discriminator's grads; they are not used.
            self.discriminator_optimizer.zero_grad(set_to_none=True)
        with torch.no_grad():
            metrics["loss"] = float(loss)
            metrics.update({name: float(value) for name, value in terms.items()})
            metrics["l1_rgb"] = float((output - target).abs().mean()) / 2  # in [0, 1] RGB units
        return metrics


def mse_reconstruction_step(
    autoencoder: nn.Module, *, lr: float = 1e-3, precision: str = "float32"
) -> ReconstructionStep:
    """The ``ae_mse`` recipe's step on `autoencoder`: MSE only, AdamW at a constant `lr`.

    AdamW with β1 0.9 and weight decay 1e-4 as the recipe (whose lr is 1e-3, one-cycle), under
    `precision` ("float32", "bfloat16" or "auto", `resolve_precision`).
    """
    from core.config import ReconstructionLossConfig

    optimizer = make_optimizer(autoencoder.parameters(), "adamw", lr=lr)
    return ReconstructionStep(
        autoencoder, optimizer, ReconstructionLossConfig(mse=1.0), precision=precision
    )


def memorise_autoencoder(
    images: np.ndarray,
    *,
    model_name: str = "autoencoder",
    steps: int = 600,
    lr: float = 1e-3,
    batch_size: int = 8,
    precision: str = "auto",
    every: int = 100,
    seed: int = 0,
    on_measure: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Can a fresh auto-encoder memorise a handful of crops? The "overfit a few" check.

    Trains registry model `model_name` from its seeded init with the ``ae_mse`` recipe's step at a
    constant `lr`, no schedule (`mse_reconstruction_step`) on exactly `images`: no augmentation,
    no windows, each batch the next `batch_size` images of a reshuffled cycle. Every `every` steps
    it measures the mean |x - x̂| of all the images' reconstructions in eval mode (BN running
    statistics, as a shipped network runs), beside the flat mean-colour bar (`flat_colour_l1`).
    A set-up whose optimisation works goes well below the bar on the very crops it trains on; one
    that hovers at it after hundreds of steps is limited by its optimisation, not by its data or
    its augmentation. Leaves torch's global random state as it was.

    Args:
        images: (N, s, s, 3) uint8 crops, s a multiple of 32.
        model_name: a registry auto-encoder (default the seed's, spec §5.1).
        steps: optimiser steps.
        lr: AdamW learning rate (the ``ae_mse`` recipe's is 1e-3).
        batch_size: images per step.
        precision: "float32", "bfloat16" or "auto" (`resolve_precision`).
        every: measure the reconstructions every this many steps (and after the last).
        seed: the network's init and the batch order.
        on_measure: called with each history row as it is measured (a long run shows progress).

    Returns:
        model, images (N), side_px, batch_size, lr, precision (resolved), steps, flat_l1 (mean
        over the images), history [{step, l1, elapsed_s}] with l1 in [0, 1] (RGB / 255).
    """
    import time

    from core.detect.reconstruction import flat_colour_l1, reconstruct_batch, reconstruction_l1
    from core.models import create_model
    from core.train.data import ReconstructionBatch

    crops = np.asarray(images)
    if crops.ndim != 4 or crops.shape[3] != 3 or crops.dtype != np.uint8 or len(crops) == 0:
        raise ValueError(f"images must be (N, s, s, 3) uint8 with N >= 1, got {crops.shape}")
    if steps < 1 or every < 1 or batch_size < 1 or lr <= 0:
        raise ValueError("need steps, every and batch_size >= 1 and lr > 0")
    rails = torch.zeros(crops.shape[:3], dtype=torch.uint8)  # the MSE step does not read them
    rng = np.random.default_rng(seed)
    order: list[int] = []

    def next_batch() -> ReconstructionBatch:
        while len(order) < batch_size:
            order.extend(rng.permutation(len(crops)).tolist())
        chosen = [order.pop(0) for _ in range(batch_size)]
        return ReconstructionBatch(images=torch.from_numpy(crops[chosen]), rail_mask=rails[chosen])

    def mean_l1(model: nn.Module) -> float:
        model.eval()
        rebuilt = reconstruct_batch(model, crops, "cpu")
        model.train()
        pairs = zip(crops, rebuilt, strict=True)
        return float(np.mean([reconstruction_l1(x, x_hat) for x, x_hat in pairs]))

    history = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = create_model(model_name).train()
        step = mse_reconstruction_step(model, lr=lr, precision=precision)
        start = time.perf_counter()
        for done in range(1, steps + 1):
            step(next_batch())
            if done % every == 0 or done == steps:
                elapsed = time.perf_counter() - start
                history.append({"step": done, "l1": mean_l1(model), "elapsed_s": elapsed})
                if on_measure is not None:
                    on_measure(history[-1])
    return {
        "model": model_name,
        "images": len(crops),
        "side_px": int(crops.shape[1]),
        "batch_size": batch_size,
        "lr": lr,
        "precision": step.precision,
        "steps": steps,
        "flat_l1": float(np.mean([flat_colour_l1(x) for x in crops])),
        "history": history,
    }
