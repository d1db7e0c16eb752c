"""The one training loop: ``fit(step, batches, ...)``.

Everything method-specific lives in the *step* (forward, loss, backward, optimiser step; see
`core.train.steps`); everything about running a job lives here: seeding, the learning-rate
schedule, a tqdm bar, a progress callback for the app, ``metrics.jsonl``, checkpoints and resume.

Batches are drawn by step index (``batches(i)``), and every random draw for step ``i`` comes from
a generator derived from (seed, i). That is what makes a resumed run byte-identical to an
uninterrupted one without pickling any generator state.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from core.io.images import write_bytes

CHECKPOINT_FORMAT = 1
Schedule = Callable[[int], float]  # step index -> learning-rate multiplier in [0, 1]
ProgressCallback = Callable[[dict[str, Any]], None]


class TrainStep(Protocol):
    """What `fit` needs from a step: the module to checkpoint, its optimisers, and a call."""

    model: nn.Module
    optimizers: Sequence[torch.optim.Optimizer]

    def __call__(self, batch: Any) -> dict[str, float]: ...


@dataclass(frozen=True)
class FitResult:
    """Outcome of `fit`.

    Attributes:
        steps: steps completed in total (including those before a resume).
        history: one dict per log line: step, lr, elapsed_s and the window-averaged step metrics.
        train_time_s: training wall time in seconds, including the time before a resume (read
            from the checkpoint's history), so a resumed run reports what the whole run cost.
        resumed_from: the step a checkpoint was resumed from, 0 for a fresh run.
    """

    steps: int
    history: list[dict[str, Any]] = field(default_factory=list)
    train_time_s: float = 0.0
    resumed_from: int = 0

    @property
    def final_metrics(self) -> dict[str, Any]:
        return dict(self.history[-1]) if self.history else {}


def make_schedule(
    name: str,
    total_steps: int,
    *,
    milestones: Sequence[float] = (),
    gamma: float = 0.1,
    warmup: float = 0.0,
) -> Schedule:
    """Learning-rate multiplier per step.

    Args:
        name: "multistep" (x `gamma` at each milestone, the seed's MultiStepLR), "onecycle"
            (linear warm-up, then cosine to 0) or "constant".
        total_steps: steps of the whole run.
        milestones: multistep boundaries as fractions of `total_steps`.
        gamma: multistep factor.
        warmup: fraction of `total_steps` with a linear ramp from ~0 to 1.
    """
    warmup_steps = int(round(warmup * total_steps))
    boundaries = sorted(int(round(m * total_steps)) for m in milestones)

    def ramp(i: int) -> float:
        return (i + 1) / warmup_steps if i < warmup_steps else 1.0

    if name == "constant":
        return ramp
    if name == "multistep":
        return lambda i: ramp(i) * gamma ** sum(i >= b for b in boundaries)
    if name == "onecycle":

        def onecycle(i: int) -> float:
            if i < warmup_steps:
                return ramp(i)
            span = max(1, total_steps - warmup_steps)
            return 0.5 * (1.0 + math.cos(math.pi * (i - warmup_steps) / span))

        return onecycle
    raise ValueError(f"unknown schedule {name!r}; use multistep, onecycle or constant")


def save_checkpoint(
    directory: Path,
    step: TrainStep,
    completed: int,
    seed: int,
    history: list[dict[str, Any]],
    run_key: str = "",
) -> None:
    """Write ``model.safetensors``, ``state.pt`` (optimisers, RNG) and, last, ``progress.json``.

    ``progress.json`` is written last, so its presence means the other two are complete.
    ``state.pt`` is ours alone and holds only tensors and plain containers, so it loads with
    ``weights_only=True``.
    """
    import io

    from safetensors.torch import save

    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in step.model.state_dict().items()}
    write_bytes(directory / "model.safetensors", save(tensors))
    buffer = io.BytesIO()
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "step": completed,
            "optimizers": [opt.state_dict() for opt in step.optimizers],
            "torch_rng": torch.get_rng_state(),
        },
        buffer,
    )
    write_bytes(directory / "state.pt", buffer.getvalue())
    record = {
        "format": CHECKPOINT_FORMAT,
        "model": getattr(step.model, "model_name", type(step.model).__name__),
        "step": completed,
        "seed": seed,
        "run_key": run_key,
        "history": history,
    }
    write_bytes(directory / "progress.json", json.dumps(record).encode("utf-8"))


def load_checkpoint(
    directory: Path, step: TrainStep, seed: int, run_key: str = ""
) -> tuple[int, list[dict]]:
    """Restore a checkpoint written by `save_checkpoint`; returns (completed steps, history).

    Raises:
        ValueError: the checkpoint is from another seed, format or run key, or is torn.
    """
    from safetensors.torch import load_file

    record = json.loads((directory / "progress.json").read_text(encoding="utf-8"))
    if record.get("format") != CHECKPOINT_FORMAT or record.get("seed") != seed:
        raise ValueError(
            f"{directory}: checkpoint has format {record.get('format')} and seed "
            f"{record.get('seed')}, this run format {CHECKPOINT_FORMAT} and seed {seed}; "
            "use a fresh output folder or resume=False"
        )
    if record.get("run_key", "") != run_key:
        raise ValueError(
            f"{directory}: checkpoint belongs to another configuration (run key "
            f"{record.get('run_key')!r}, this run {run_key!r}); use a fresh output folder or "
            "resume=False (--no-resume)"
        )
    state = torch.load(directory / "state.pt", weights_only=True)
    if state["step"] != record["step"]:
        raise ValueError(f"{directory}: state.pt and progress.json disagree; checkpoint is torn")
    step.model.load_state_dict(load_file(directory / "model.safetensors"), strict=True)
    for optimizer, opt_state in zip(step.optimizers, state["optimizers"], strict=True):
        optimizer.load_state_dict(opt_state)
    torch.set_rng_state(state["torch_rng"])
    return int(record["step"]), list(record["history"])


def fit(
    step: TrainStep,
    batches: Callable[[int], Any] | Sequence[Any],
    *,
    steps: int | None = None,
    epochs: int | None = None,
    schedule: Schedule | None = None,
    out_dir: str | os.PathLike | None = None,
    seed: int = 0,
    checkpoint_every: int = 0,
    resume: bool = True,
    progress: ProgressCallback | None = None,
    log_every: int = 10,
    progress_bar: bool = True,
    threads: int | None = None,
    run_key: str = "",
) -> FitResult:
    """Run `step` on batches 0 .. steps-1, with checkpoints and resume.

    Args:
        step: owns the model, its optimisers, forward/loss/backward/update; returns float metrics.
        batches: ``batches(i)`` gives the batch for step i (deterministic in i), or a sequence
            that is cycled.
        steps: total steps.
        epochs: instead of `steps`, with a sized `batches`: steps = epochs x len(batches).
        schedule: learning-rate multiplier per step (see `make_schedule`); None is constant.
        out_dir: run folder for ``metrics.jsonl`` and ``checkpoint/``; None writes nothing.
        seed: seeds torch once, at the start of a fresh run.
        checkpoint_every: steps between checkpoints (0: only the final one); needs `out_dir`.
        resume: continue from ``out_dir/checkpoint`` when it exists.
        progress: called every `log_every` steps and at the end with a dict of step, total, lr,
            elapsed_s and the averaged metrics (the app shows these).
        log_every: steps per log line.
        progress_bar: show a tqdm bar on stderr.
        threads: torch intra-op threads; None leaves torch's setting.
        run_key: identifies the configuration (e.g. a hash of the resolved recipe); a checkpoint
            with another key is refused rather than silently resumed.

    Returns:
        FitResult with the history of log lines.
    """
    from tqdm import tqdm

    if steps is None:
        if epochs is None or not hasattr(batches, "__len__"):
            raise ValueError("give steps, or epochs with a sized batch source")
        steps = epochs * len(batches)  # type: ignore[arg-type]
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if threads is not None:
        torch.set_num_threads(threads)
    get_batch = batches if callable(batches) else lambda i: batches[i % len(batches)]
    schedule = schedule or (lambda i: 1.0)
    run_dir = Path(out_dir) if out_dir is not None else None
    ckpt_dir = run_dir / "checkpoint" if run_dir is not None else None

    start, history = 0, []
    if ckpt_dir is not None and resume and (ckpt_dir / "progress.json").is_file():
        start, history = load_checkpoint(ckpt_dir, step, seed, run_key)
    else:
        torch.manual_seed(seed)
    for optimizer in step.optimizers:
        for group in optimizer.param_groups:
            group.setdefault("initial_lr", group["lr"])
    metrics_file = None
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        # Rewrite the log from the checkpoint's history, dropping lines past the resume point.
        lines = "".join(json.dumps(h) + "\n" for h in history)
        (run_dir / "metrics.jsonl").write_text(lines, encoding="utf-8")
        metrics_file = open(run_dir / "metrics.jsonl", "a", encoding="utf-8")  # noqa: SIM115

    step.model.train()
    # Time spent before a resume, so elapsed_s and train_time_s describe the whole run.
    earlier_s = float(history[-1]["elapsed_s"]) if history else 0.0
    began = time.perf_counter() - earlier_s
    window: dict[str, float] = {}
    window_count = 0
    bar = tqdm(
        total=steps, initial=start, disable=not progress_bar, dynamic_ncols=True, mininterval=1.0
    )
    try:
        for i in range(start, steps):
            factor = schedule(i)
            for optimizer in step.optimizers:
                for group in optimizer.param_groups:
                    group["lr"] = group["initial_lr"] * factor
            for key, value in step(get_batch(i)).items():
                window[key] = window.get(key, 0.0) + float(value)
            window_count += 1
            bar.update(1)
            done = i + 1
            if done % log_every == 0 or done == steps:
                line = {
                    "step": done,
                    "total": steps,
                    "lr": step.optimizers[0].param_groups[0]["lr"] if step.optimizers else 0.0,
                    "elapsed_s": round(time.perf_counter() - began, 3),
                    **{k: v / window_count for k, v in window.items()},
                }
                window, window_count = {}, 0
                history.append(line)
                bar.set_postfix({k: f"{v:.4g}" for k, v in line.items() if k not in ("total",)})
                if metrics_file is not None:
                    metrics_file.write(json.dumps(line) + "\n")
                    metrics_file.flush()
                if progress is not None:
                    progress(line)
            at_checkpoint = checkpoint_every > 0 and done % checkpoint_every == 0
            if ckpt_dir is not None and (at_checkpoint or done == steps):
                save_checkpoint(ckpt_dir, step, done, seed, history, run_key)
    finally:
        bar.close()
        if metrics_file is not None:
            metrics_file.close()
    step.model.eval()
    return FitResult(
        steps=steps,
        history=history,
        train_time_s=time.perf_counter() - began,
        resumed_from=start,
    )
