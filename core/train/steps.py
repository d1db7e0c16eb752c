"""One step class per training method; each owns forward, loss, backward and the optimiser step.

`core.train.loop.fit` calls ``step(batch) -> dict[str, float]`` and checkpoints ``step.model``
and ``step.optimizers``; nothing else about the method leaks into the loop.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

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
    """

    def __init__(
        self,
        model: nn.Module,
        optimizer: torch.optim.Optimizer,
        *,
        channels_last: bool = False,
        precision: str = "float32",
    ) -> None:
        self.model = model
        self.precision = resolve_precision(precision)
        self.optimizer = optimizer
        self.optimizers = [optimizer]
        self.channels_last = channels_last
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
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            metrics = {"loss": float(loss)}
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


def time_patchclass_steps(
    model_name: str = "patchclass_k21",
    *,
    batch_size: int = 24,
    side: int = 64,
    precision: str = "auto",
    repeats: int = 10,
    warmup: int = 2,
    seed: int = 0,
) -> dict[str, float | int | str]:
    """Median wall time of one PatchClass training step (forward, masked CE, backward, SGD).

    The batch is random (uint8 images, random targets, every pixel in the loss), so the figure is
    the network's cost alone; sampling and augmentation add ~5 % in a real run (`PatchBatches`).
    Uses torch's current thread setting and leaves torch's global random state as it was.

    Returns:
        model, batch_size, side_px, precision (resolved), repeats, step_median_s, step_min_s,
        images_per_s.
    """
    import statistics
    import time

    import numpy as np

    from core.models import create_model
    from core.train.data import SegmentationBatch

    if batch_size < 1 or side < 8 or repeats < 1 or warmup < 0:
        raise ValueError("need batch_size >= 1, side >= 8, repeats >= 1 and warmup >= 0")
    rng = np.random.default_rng(seed)
    batch = SegmentationBatch(
        images=torch.from_numpy(rng.integers(0, 256, (batch_size, side, side, 3), dtype=np.uint8)),
        target=torch.from_numpy(rng.integers(0, 2, (batch_size, side, side), dtype=np.uint8)),
        loss_mask=torch.ones((batch_size, side, side), dtype=torch.bool),
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = create_model(model_name).train()
    step = PatchClassStep(model, make_optimizer(model.parameters()), precision=precision)
    times = []
    for i in range(warmup + repeats):
        start = time.perf_counter()
        step(batch)
        if i >= warmup:
            times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {
        "model": model_name,
        "batch_size": batch_size,
        "side_px": side,
        "precision": step.precision,
        "repeats": repeats,
        "step_median_s": median,
        "step_min_s": min(times),
        "images_per_s": batch_size / median,
    }
