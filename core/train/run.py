"""Run a recipe: data -> fit -> weights + card (``python -m core train``, and `core.adapt`).

The recipe says everything (see `core.config`). Generated data is cached under
``.cache/railsight/``; the run folder holds ``metrics.jsonl`` and a checkpoint, so an interrupted
run resumes where it stopped. A recipe with ``train.init_weights`` starts from those weights
(fine-tuning, e.g. `core.adapt`) instead of a fresh initialisation.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]
# validation(model) -> (card metrics, card localise {density_kernel, threshold} or None)
Validation = Callable[[Any], tuple[dict[str, Any], dict[str, Any] | None]]


@dataclass(frozen=True, slots=True)
class TrainOptions:
    """How a run behaves, apart from the recipe.

    Attributes:
        resume: continue from the run folder's checkpoint when its recipe matches.
        progress_bar: show a tqdm bar on stderr.
        evaluate: compute the card's validation metrics (and the default (K, θ)).
    """

    resume: bool = True
    progress_bar: bool = True
    evaluate: bool = True


class ProgressSink:
    """Echo phase messages to stderr and append every event to a JSON-lines file."""

    def __init__(self, path: Path | None, quiet: bool) -> None:
        self.path = path
        self.quiet = quiet
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)

    def __call__(self, event: dict[str, Any]) -> None:
        if "message" in event and not self.quiet:
            print(f"[{event.get('phase', 'train')}] {event['message']}", file=sys.stderr)
        if self.path is not None:
            with open(self.path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps({"phase": "train", **event}) + "\n")


@dataclass(frozen=True)
class RunProgress:
    """Where a run stands, read back from its JSON-lines progress file (`read_progress`).

    Attributes:
        phase: the last event's phase ("frames", "data", "eval", "train", "done", ...).
        message: the last phase message.
        step: optimiser steps done; total: steps in all (0 before training starts).
        elapsed_s: training time so far, s.
        eta_s: remaining training time at the rate so far, s (None before the first line).
        losses: (step, mean loss) of every training line of the latest run, for the live chart.
    """

    phase: str = ""
    message: str = ""
    step: int = 0
    total: int = 0
    elapsed_s: float = 0.0
    eta_s: float | None = None
    losses: tuple[tuple[int, float], ...] = ()

    @property
    def fraction(self) -> float:
        """Training progress in [0, 1]."""
        return min(1.0, self.step / self.total) if self.total else 0.0


def read_progress(path: Path) -> RunProgress:
    """Parse a progress file written by `ProgressSink`; a missing or torn last line is skipped.

    The file is appended to while it is read: a half-written last line is not an error.
    """
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return RunProgress()
    phase = message = ""
    step = total = 0
    elapsed = 0.0
    losses: list[tuple[int, float]] = []
    for line in lines:
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if not isinstance(event, dict):
            continue
        phase = str(event.get("phase", phase))
        message = str(event.get("message", message))
        if "step" in event and "total" in event:
            if int(event["step"]) < step or (total and int(event["total"]) != total):
                losses = []  # a second run in the same file (core adapt --railmask): start over
            step, total = int(event["step"]), int(event["total"])
            elapsed = float(event.get("elapsed_s", elapsed))
            if "loss" in event:
                losses.append((step, float(event["loss"])))
    eta = elapsed / step * (total - step) if step else None
    return RunProgress(phase, message, step, total, elapsed, eta, tuple(losses))


def train_recipe(
    recipe,
    out_path: Path,
    *,
    run_dir: Path,
    sink,
    options: TrainOptions = TrainOptions(),
    recipe_reference: str = "",
    overrides: tuple[str, ...] = (),
    extra_card: dict[str, Any] | None = None,
    validation: Validation | None = None,
) -> dict[str, Any]:
    """Train `recipe` and write weights + card to `out_path` (and ``.json`` beside it).

    Args:
        recipe: a resolved recipe (`core.config.load_recipe`).
        out_path: the ``.safetensors`` file to write.
        run_dir: run folder (metrics.jsonl, checkpoint).
        sink: progress callback, called with event dicts (see `ProgressSink`).
        options: resume / progress bar / validation.
        recipe_reference: the recipe file as the card names it.
        overrides: the ``key=value`` overrides applied to it, for the card.
        extra_card: more card fields (e.g. `core.adapt`'s before/after table), read after
            training (and after `validation`), so either may still fill it in.
        validation: ``validation(model) -> (metrics, localise or None)`` replacing the recipe's
            world validation (e.g. `core.adapt`'s held-out frames of a line).

    Returns:
        The card written.
    """
    import torch

    from core.config import to_dict
    from core.io.weights import save_weights

    torch.set_num_threads(_threads_of(recipe))
    began = time.perf_counter()
    trainers = {
        "patchclass": train_patchclass,
        "railmask": train_railmask,
        "autoencoder": train_autoencoder,
        "patchdiff": train_patchdiff,
        "ensemble": train_ensemble,
    }
    model, card = trainers[recipe.recipe.kind](recipe, run_dir, sink, options, validation)
    card = {
        "name": out_path.stem,
        "recipe": recipe_reference,
        "resolved_config": to_dict(recipe),
        "overrides": list(overrides),
        "seed": recipe.recipe.seed,
        "description": recipe.recipe.description,
        **card,
        **(extra_card or {}),
        "total_time_s": round(time.perf_counter() - began, 1),
    }
    # The auto-encoders are 3.3 M parameters: stored at half precision to keep the shipped set
    # small (their metrics were measured on the rounded model, see train_autoencoder).
    storage = "float16" if recipe.recipe.kind == "autoencoder" else "float32"
    save_weights(model, card, out_path, storage=storage)
    sink({"phase": "done", "message": f"wrote {out_path} and {out_path.with_suffix('.json').name}"})
    return card


REVALIDATED_KINDS = ("patchclass", "patchdiff", "ensemble")


def revalidate(
    recipe,
    weights_path: Path,
    *,
    run_dir: Path,
    sink,
    recipe_reference: str = "",
    overrides: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Rerun a trained detector's validation and default (K_d, θ) as its recipe's ``[eval]`` says.

    For weights trained by `recipe` before its ``[eval]`` changed (a new grid or ``pick`` rule):
    nothing retrains. The card's ``metrics``, ``localise``, ``resolved_config`` and ``overrides``
    are rewritten (atomically) and ``revalidated`` says when; the training fields stay, and the
    weights file is not touched, so its sha256 stays true. The validation set is the recipe's,
    rendered by today's world code.

    Raises:
        ValueError: a recipe kind without a detector validation, or a recipe that differs from
            the one in the card beyond ``[eval]`` (those weights need retraining).
        FileNotFoundError / WeightsError: no such weights, or a bad card.
    """
    import dataclasses
    from datetime import UTC, datetime

    import torch

    from core.config import load_recipe, parse_recipe, to_dict
    from core.detect.reconstruction import detector_from_weights
    from core.io.images import write_text
    from core.io.weights import card_path, load_card

    kind = recipe.recipe.kind
    if kind not in REVALIDATED_KINDS:
        raise ValueError(f"--validate-only works for {', '.join(REVALIDATED_KINDS)} recipes")
    card = load_card(weights_path)
    trained = parse_recipe(card["resolved_config"])
    threads = _threads_of(recipe)
    # The thread count is how fast the validation runs, not what was trained: the card keeps the
    # training run's, and `recipe` may give another one for this validation.
    as_trained = _with_threads(recipe, _threads_of(trained))
    if dataclasses.replace(trained, eval=recipe.eval) != as_trained:
        raise ValueError(
            f"{weights_path}: the recipe differs from the one these weights were trained with "
            f"beyond [eval] (their overrides: {card.get('overrides') or 'none'}); give the same "
            "overrides, or retrain"
        )
    torch.set_num_threads(threads)
    detector = detector_from_weights(weights_path)
    if kind == "ensemble":  # its validation set is the first member's (train_ensemble)
        first = load_recipe(member_recipe_path(recipe.ensemble.members[0]))
        metrics, localise = validate_detector(
            detector, dataclasses.replace(first, eval=recipe.eval), run_dir, sink
        )
    else:
        metrics, localise = validate_detector(detector, recipe, run_dir, sink)
    card.update(
        {
            "metrics": metrics,
            "localise": localise,
            "resolved_config": to_dict(as_trained),
            "overrides": _training_overrides(card.get("overrides") or [], overrides),
            "recipe": recipe_reference or card.get("recipe", ""),
            "revalidated": datetime.now(UTC).isoformat(timespec="seconds"),
            "revalidated_threads": threads,
        }
    )
    text = json.dumps(card, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    write_text(card_path(weights_path), text)
    sink({"phase": "done", "message": f"rewrote {card_path(weights_path)}"})
    return card


def _threads_of(recipe) -> int:
    return (recipe.ensemble if recipe.recipe.kind == "ensemble" else recipe.train).threads


def _with_threads(recipe, threads: int):
    import dataclasses

    if recipe.recipe.kind == "ensemble":
        return dataclasses.replace(
            recipe, ensemble=dataclasses.replace(recipe.ensemble, threads=threads)
        )
    return dataclasses.replace(recipe, train=dataclasses.replace(recipe.train, threads=threads))


def _training_overrides(trained: list[str], given: tuple[str, ...]) -> list[str]:
    """The overrides a revalidated card records: the training run's thread count, not this one's."""
    thread_keys = ("train.threads=", "ensemble.threads=")
    kept = [item for item in given if not item.startswith(thread_keys)]
    return kept + [item for item in trained if item.startswith(thread_keys)]


def recipe_reference(path: Path) -> str:
    """A recipe path as a card names it: relative to the repository when inside it."""
    resolved = path.resolve()
    return str(resolved.relative_to(REPO_ROOT)) if resolved.is_relative_to(REPO_ROOT) else str(path)


def _build_model(recipe, seed: int):
    import torch

    from core.models import create_model

    # Model initialisation is the one torch draw before `fit` seeds torch itself.
    torch.manual_seed(seed)
    model = create_model(recipe.model.name, **recipe.model.overrides)
    if recipe.train.init_weights:
        _load_init(model, recipe)
    return model


def _load_init(model, recipe) -> None:
    """Start from ``train.init_weights`` (fine-tuning): same architecture, strict tensors.

    Raises:
        WeightsError: the weights are for another model or do not fit this one.
    """
    from core.io.weights import WeightsError, check_state_dict, load_card, read_state_dict
    from core.io.weights import resolve_weights as resolve

    path = resolve(recipe.train.init_weights)
    card = load_card(path)
    if card.get("model") != recipe.model.name:
        raise WeightsError(
            f"train.init_weights {recipe.train.init_weights!r} is a {card.get('model')!r}; "
            f"this recipe trains a {recipe.model.name!r}"
        )
    state, _ = read_state_dict(path)
    check_state_dict(model, state, str(path))
    model.load_state_dict(state, strict=True)


def _optimizer(model, train):
    """The recipe's optimiser over all of the model's parameters (``[train]`` section)."""
    from core.train.steps import make_optimizer

    return make_optimizer(
        model.parameters(),
        train.optimizer,
        lr=train.lr,
        momentum=train.momentum,
        weight_decay=train.weight_decay,
    )


def _fit(recipe, step, batches, run_dir: Path, sink, options: TrainOptions):
    import hashlib

    from core.config import to_dict
    from core.train.loop import fit, make_schedule

    train = recipe.train
    schedule = make_schedule(
        train.schedule,
        train.steps,
        milestones=train.milestones,
        gamma=train.gamma,
        warmup=train.warmup,
    )
    return fit(
        step,
        batches,
        steps=train.steps,
        schedule=schedule,
        out_dir=run_dir,
        seed=recipe.recipe.seed,
        checkpoint_every=train.checkpoint_every,
        resume=options.resume,
        progress=lambda line: sink({"phase": "train", **line}),
        log_every=train.log_every,
        progress_bar=options.progress_bar,
        run_key=hashlib.sha256(json.dumps(to_dict(recipe), sort_keys=True).encode()).hexdigest(),
    )


def train_patchclass(
    recipe, run_dir: Path, sink, options: TrainOptions, validation: Validation | None = None
) -> tuple[Any, dict[str, Any]]:
    """Train a local (PatchClass) net; validate on a held-out FishyRails set for (K, θ)."""
    from core.train.data import prepare_patch_pools

    pools = prepare_patch_pools(recipe.data, progress=sink)
    model = _build_model(recipe, recipe.recipe.seed)
    validate = validation or (lambda trained: validate_local(trained, recipe, run_dir, sink))
    return model, _train_on_patches(recipe, pools, model, run_dir, sink, options, validate)


def _train_on_patches(
    recipe, pools, model, run_dir: Path, sink, options: TrainOptions, validate: Validation
) -> dict[str, Any]:
    """PatchClass and PatchDiff alike: masked CE on `PatchBatches` of `pools`, then `validate`.

    Returns:
        The card fields of the run (`_training_card`), with ``metrics`` and ``localise`` from
        ``validate(model)`` when ``options.evaluate``.
    """
    from core.train.data import PatchBatches
    from core.train.steps import PatchClassStep

    train = recipe.train
    step = PatchClassStep(
        model, _optimizer(model, train), precision=train.precision, anchor=train.anchor
    )
    batches = PatchBatches(
        pools, recipe.sampling, recipe.augment, train.batch_size, recipe.recipe.seed
    )
    result = _fit(recipe, step, batches, run_dir, sink, options)
    side = recipe.sampling.sub_crop
    data = {**pools.description, "sub_crop": side}
    card = _training_card(data, result, train.batch_size, side, step.precision)
    if options.evaluate:
        metrics, localise = validate(model)
        card["metrics"] = metrics
        if localise is not None:
            card["localise"] = localise
    return card


def _training_card(
    data: dict[str, Any], result, batch_size: int, side: int, precision: str
) -> dict[str, Any]:
    """What every run's card says about its training; ``metrics`` is left for validation."""
    return {
        "data": data,
        "train_time_s": round(result.train_time_s, 1),
        "train_final": result.final_metrics,
        "throughput": _throughput(result, batch_size, side, precision),
        "metrics": {},
    }


def _throughput(result, batch_size: int, side: int, precision: str) -> dict[str, float | str]:
    """Speed of the run and the precision it ran at (``train.precision = "auto"`` resolved)."""
    steps = result.steps - result.resumed_from
    if steps <= 0 or result.train_time_s <= 0:
        return {"precision": precision}
    rate = steps / result.train_time_s
    return {
        "steps_per_s": round(rate, 3),
        "images_per_s": round(rate * batch_size, 1),
        "image_side_px": side,
        "precision": precision,
    }


def member_recipe_path(member: str) -> Path:
    """An ensemble member's recipe path, found from any working directory.

    Absolute, or relative to the working directory, or else to the repository (how the shipped
    ``local_rf21_rf51`` names its members, so the shipped recipe reruns from any folder).

    Raises:
        FileNotFoundError: the recipe is in neither place (both named).
    """
    path = Path(member)
    if path.is_absolute() or path.is_file():
        return path
    if (REPO_ROOT / path).is_file():
        return REPO_ROOT / path
    raise FileNotFoundError(
        f"ensemble member {member}: no such recipe in {Path.cwd()} or in {REPO_ROOT}"
    )


def train_ensemble(
    recipe, run_dir: Path, sink, options: TrainOptions, validation: Validation | None = None
) -> tuple[Any, dict[str, Any]]:
    """Train each member recipe in turn through `train_recipe`, then average them.

    Each member's weights and card go to ``run_dir / memberI.safetensors`` (its run folder
    ``run_dir / memberI``); the members are not validated alone, the ensemble is: by
    `validation`, or on the first member's FishyRails validation set with this recipe's grid.

    Raises:
        ValueError: a member recipe that is not a PatchClass recipe (named).
    """
    import dataclasses

    from core.config import load_recipe
    from core.io.weights import load_weights
    from core.models.ensemble import ensemble_of

    paths = [member_recipe_path(path) for path in recipe.ensemble.members]
    recipes = [load_recipe(path) for path in paths]  # every member checked before any trains
    for path, member in zip(paths, recipes, strict=True):
        if member.recipe.kind != "patchclass":
            raise ValueError(
                f"ensemble member {path}: a {member.recipe.kind!r} recipe; members must be "
                'PatchClass recipes (kind = "patchclass")'
            )
    members, cards = [], []
    for i, (path, member) in enumerate(zip(paths, recipes, strict=True)):
        sink({"phase": "member", "message": f"member {i + 1} of {len(paths)}: {path}"})
        out = run_dir / f"member{i}.safetensors"
        train_recipe(
            member,
            out,
            run_dir=run_dir / f"member{i}",
            sink=sink,
            options=dataclasses.replace(options, evaluate=False),
            recipe_reference=recipe_reference(path),
        )
        loaded = load_weights(out)  # the card as written (model, sha256) and the tensors as stored
        members.append(loaded.model)
        cards.append(
            {
                "recipe": recipe_reference(path),
                "weights": str(out.resolve()),
                "model": loaded.card["model"],
                "receptive_field": loaded.card.get("receptive_field"),
                "init_weights": member.train.init_weights,
                "train_time_s": loaded.card["train_time_s"],
                "sha256": loaded.card["sha256"],
            }
        )
    model = ensemble_of(members)
    card: dict[str, Any] = {
        "members": cards,
        "train_time_s": round(sum(c["train_time_s"] for c in cards), 1),
        "metrics": {},
    }
    if options.evaluate:
        if validation is not None:
            metrics, localise = validation(model)
        else:
            grid = dataclasses.replace(recipes[0], eval=recipe.eval)
            metrics, localise = validate_local(model, grid, run_dir, sink)
        card["metrics"] = metrics
        if localise is not None:
            card["localise"] = localise
    return model, card


def validate_local(model, recipe, run_dir: Path, sink) -> tuple[dict, dict | None]:
    """FishyRails validation (seed disjoint from training) -> metrics and default (K, θ)."""
    from core.detect.pipeline import LocalDetector

    detector = LocalDetector(model.eval(), {"model": getattr(model, "model_name", "")})
    return validate_detector(detector, recipe, run_dir, sink)


def validate_detector(
    detector, recipe, run_dir: Path, sink, report_name: str = "val_report.json"
) -> tuple[dict, dict | None]:
    """Any detector on the recipe's FishyRails validation set -> metrics and default (K, θ).

    The set (``data.val_fishy`` crops, ``data.val_seed``, ``data.crop_scale``) is generated once
    and cached; its seed is disjoint from every training seed. The full report goes to
    ``run_dir / report_name``.
    """
    from core.data.synth import write_fishy
    from core.evaluate import CARD_METRIC_KEYS, evaluate_folder
    from core.train.data import _is_complete, _mark_complete, cache_dir

    data = recipe.data
    key = {"n": data.val_fishy, "seed": data.val_seed, "kind": "fishy"}
    if tuple(data.crop_scale) != (1.0, 1.0):  # only when set, so earlier caches stay valid
        key["crop_scale"] = list(data.crop_scale)
    folder = cache_dir("fishy", key)
    if not _is_complete(folder):
        sink({"phase": "eval", "message": f"writing {data.val_fishy} FishyRails validation crops"})
        write_fishy(folder / "set", data.val_fishy, data.val_seed, crop_scale=data.crop_scale)
        _mark_complete(folder, key)
    sink({"phase": "eval", "message": f"evaluating {detector.name or 'the detector'}"})
    report = evaluate_folder(
        detector,
        folder / "set",
        kernels=recipe.eval.kernels,
        thresholds=recipe.eval.thresholds,
        progress=lambda i, n: sink({"phase": "eval", "done": i, "total": n}),
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / report_name).write_text(json.dumps(report, indent=2), encoding="utf-8")
    summary = {k: report.get(k) for k in CARD_METRIC_KEYS}
    metrics = {"fishy_val": {"seed": data.val_seed, **summary}}
    return metrics, _pick_default(detector, report, folder / "set", recipe.eval, sink)


def _pick_default(detector, report: dict, set_dir: Path, choice, sink) -> dict[str, Any]:
    """The card's ``localise``: the default (K_d, θ) by the recipe's ``eval.pick`` rule.

    "best" is the validation F1 arg-max; "bounded" and "robust" add ``pick``, what the rule saw
    at the chosen setting (`core.evaluate.pick_setting`, `core.robustness.robust_setting`).
    """
    from core.evaluate import best_setting, bounded_record, grid_at, pick_setting

    if choice.pick == "best":
        kernel, threshold = best_setting(report)
        return {"density_kernel": int(kernel), "threshold": float(threshold)}
    if choice.pick == "bounded":
        kernel, threshold = pick_setting(report)
        record = bounded_record("the validation set", grid_at(report, kernel, threshold))
    else:
        from core.robustness import robust_setting

        sink({"phase": "eval", "message": "choosing the default under the corruption battery"})
        kernel, threshold, record = robust_setting(
            detector,
            set_dir,
            report,
            corruptions=choice.pick_corruptions,
            limit=choice.pick_limit or None,
            kernels=choice.kernels,
            thresholds=choice.thresholds,
            progress=lambda i, n: sink({"phase": "eval", "done": i, "total": n}),
        )
    return {"density_kernel": int(kernel), "threshold": float(threshold), "pick": record}


def train_autoencoder(
    recipe, run_dir: Path, sink, options: TrainOptions, validation: Validation | None = None
) -> tuple[Any, dict[str, Any]]:
    """Train an auto-encoder (seed §5) on obstacle-free rail crops.

    With ``loss.gan`` its conditional discriminator trains too (and is not shipped). The card's
    ``error_maps`` hold the plain reconstruction-error detectors' validation metrics and default
    (K, θ).
    """
    import torch

    from core.io.weights import round_to_float16
    from core.models import create_model
    from core.train.data import ReconstructionBatches, prepare_patch_pools
    from core.train.steps import ReconstructionStep, make_optimizer

    train, loss = recipe.train, recipe.loss
    if train.anchor:
        raise ValueError("train.anchor (L2-SP) is for PatchClass, PatchDiff and rail-mask recipes")
    pools = prepare_patch_pools(recipe.data, progress=sink)
    model = _build_model(recipe, recipe.recipe.seed)
    discriminator = discriminator_optimizer = None
    if loss.gan:
        torch.manual_seed(recipe.recipe.seed + 1)  # its own init draw, after the generator's
        discriminator = create_model("discriminator", in_channels=4 if loss.conditional else 3)
        discriminator_optimizer = make_optimizer(
            discriminator.parameters(),
            "adamw",
            lr=loss.discriminator_lr,
            momentum=loss.discriminator_beta1,
            weight_decay=train.weight_decay,
        )
    step = ReconstructionStep(
        model,
        _optimizer(model, train),
        loss,
        discriminator=discriminator,
        discriminator_optimizer=discriminator_optimizer,
        precision=train.precision,
    )
    batches = ReconstructionBatches(
        pools.images,
        pools.masks,
        recipe.sampling,
        recipe.augment,
        train.batch_size,
        recipe.recipe.seed,
    )
    result = _fit(recipe, step, batches, run_dir, sink, options)
    model = round_to_float16(step.autoencoder.eval())  # what is stored is what is validated
    description = {k: v for k, v in pools.description.items() if k not in ("negatives", "objects")}
    side = recipe.sampling.sub_crop
    card = _training_card(
        {**description, "sub_crop": side}, result, train.batch_size, side, step.precision
    )
    card["segmentation_branch"] = "dropped (the seed's was never trained, w_seg = 0; spec §5.1 (a))"
    if options.evaluate:
        card.update(validate_autoencoder(model, recipe, run_dir, sink))
    return model, card


def validate_autoencoder(model, recipe, run_dir: Path, sink) -> dict[str, Any]:
    """The card's ``error_maps`` and ``metrics``: the AE's reconstruction error as a detector.

    The paper's rows: |x - x̂| for the MSE-trained, 1 - SSIM for the SSIM-trained auto-encoder
    (and |x - x̂| for the GAN ones); one reconstruction pass of the validation set each.
    """
    from core.detect.reconstruction import ReconstructionErrorDetector

    loss = recipe.loss
    kinds = ("ssim",) if loss.ssim and not loss.mse else ("abs",)
    error_maps = {}
    for kind in kinds:
        name = f"{recipe.recipe.name}:{kind}"
        detector = ReconstructionErrorDetector(model, kind, {"model": "autoencoder"}, name=name)
        metrics, localise = validate_detector(
            detector, recipe, run_dir, sink, report_name=f"val_report_{kind}.json"
        )
        error_maps[kind] = {"metrics": metrics, "localise": localise}
    metrics = {f"{kind}_error": entry["metrics"]["fishy_val"] for kind, entry in error_maps.items()}
    return {"error_maps": error_maps, "metrics": metrics}


def reconstruction_pools(pools, autoencoder_name: str, objects: int, sink):
    """`pools` with each rail crop (and the first `objects` object crops) beside its reconstruction.

    The result has 6-channel images (image ‖ uint8 reconstruction) for PatchDiff. The
    reconstructions are cached by the auto-encoder's sha256 and the crops they come from.
    """
    import hashlib

    import numpy as np

    from core.detect.reconstruction import reconstruct_batch
    from core.io.images import write_npy
    from core.io.weights import load_weights
    from core.train.data import _is_complete, _mark_complete, cache_dir

    loaded = load_weights(autoencoder_name)
    objects = min(objects, len(pools.object_images))
    crops = np.concatenate([pools.images, pools.object_images[:objects]])
    digest = hashlib.sha256(crops.tobytes()).hexdigest()[:16]
    key = {"autoencoder_sha256": loaded.card["sha256"], "crops_sha256": digest, "n": len(crops)}
    folder = cache_dir("reconstructions", key)
    path = folder / "reconstructions.npy"
    if not _is_complete(folder):
        folder.mkdir(parents=True, exist_ok=True)
        sink(
            {"phase": "data", "message": f"reconstructing {len(crops)} crops ({autoencoder_name})"}
        )
        parts = []
        for start in range(0, len(crops), 16):
            parts.append(reconstruct_batch(loaded.model, crops[start : start + 16]))
            sink({"phase": "data", "done": start + len(parts[-1]), "total": len(crops)})
        write_npy(path, np.concatenate(parts))
        _mark_complete(folder, key)
    reconstructions = np.load(path, allow_pickle=False)
    n = len(pools.images)
    return replace(
        pools,
        images=np.concatenate([pools.images, reconstructions[:n]], axis=-1),
        object_images=np.concatenate([pools.object_images[:objects], reconstructions[n:]], axis=-1),
        object_masks=pools.object_masks[:objects],
        description={
            **pools.description,
            "reconstructions": f"{len(crops)} uint8 reconstructions by {autoencoder_name} "
            f"(sha256 {loaded.card['sha256'][:12]}...)",
        },
    ), loaded


def train_patchdiff(
    recipe, run_dir: Path, sink, options: TrainOptions, validation: Validation | None = None
) -> tuple[Any, dict[str, Any]]:
    """Train PatchDiff (seed §3.5, §4.1) against one auto-encoder's uint8 reconstructions."""
    from core.detect.reconstruction import PatchDiffDetector
    from core.train.data import prepare_patch_pools

    source = recipe.reconstruction
    pools = prepare_patch_pools(recipe.data, progress=sink)
    pools, autoencoder = reconstruction_pools(pools, source.autoencoder, source.objects, sink)
    model = _build_model(recipe, recipe.recipe.seed)
    if source.init_local:
        init_from_local(model, source.init_local)

    def validate_patchdiff(trained) -> tuple[dict, dict | None]:
        card_stub = {"model": recipe.model.name}
        detector = PatchDiffDetector(
            trained.eval(), autoencoder.model, card_stub, name=recipe.recipe.name
        )
        return validate_detector(detector, recipe, run_dir, sink)

    validate = validation or validate_patchdiff
    card = _train_on_patches(recipe, pools, model, run_dir, sink, options, validate)
    return model, {
        "autoencoder": source.autoencoder,
        "autoencoder_sha256": autoencoder.card["sha256"],
        "init_local": source.init_local,
        **card,
    }


def init_from_local(model, local_weights: str) -> None:
    """Load 3-channel local weights into a 6-channel PatchDiff of the same K_p, in place.

    Every tensor is copied, except the first convolution's: its image-channel filters are the
    local detector's and its reconstruction-channel filters are zero, so the untrained PatchDiff
    computes exactly the local detector's map.

    Raises:
        WeightsError: the local weights are another architecture.
    """
    import torch

    from core.io.weights import WeightsError, load_weights

    local = load_weights(local_weights).model
    source, target = local.state_dict(), model.state_dict()
    if set(source) != set(target):
        raise WeightsError(f"{local_weights!r} is not the same network as this PatchDiff")
    # Same tensors, other meaning: filters trained on log chroma do not read RGB, nor vice versa.
    local_input = getattr(local.config, "colour_input", "rgb")
    if local_input != model.config.colour_input:
        raise WeightsError(
            f"{local_weights!r} reads colour_input {local_input!r}, this PatchDiff "
            f"{model.config.colour_input!r}; give the PatchDiff the same model override"
        )
    with torch.no_grad():
        for name, tensor in target.items():
            value = source[name]
            if value.shape == tensor.shape:
                tensor.copy_(value)
            elif value.ndim == 4 and value.shape[1] * 2 == tensor.shape[1]:
                tensor.zero_()
                tensor[:, : value.shape[1]].copy_(value)
            else:
                raise WeightsError(
                    f"{local_weights!r}: {name} is {tuple(value.shape)}, PatchDiff needs "
                    f"{tuple(tensor.shape)}"
                )


def train_railmask(
    recipe, run_dir: Path, sink, options: TrainOptions, validation: Validation | None = None
) -> tuple[Any, dict[str, Any]]:
    """Train the rail-mask proposer; the card holds the IoU on held-out synthetic frames."""
    from core.train.data import RailMaskBatches, prepare_frame_pool
    from core.train.steps import RailMaskStep

    train = recipe.train
    model = _build_model(recipe, recipe.recipe.seed)
    working_size = model.config.working_size
    pool = prepare_frame_pool(recipe.data, working_size, progress=sink)
    optimizer = _optimizer(model, train)
    step = RailMaskStep(model, optimizer, precision=train.precision, anchor=train.anchor)
    batches = RailMaskBatches(
        pool,
        recipe.augment,
        train.batch_size,
        recipe.recipe.seed,
        obstacle_fraction=recipe.data.obstacle_fraction,
    )
    result = _fit(recipe, step, batches, run_dir, sink, options)
    card = _training_card(pool.description, result, train.batch_size, working_size, step.precision)
    if options.evaluate and validation is not None:
        card["metrics"] = validation(model)[0]
    elif options.evaluate:
        val = prepare_frame_pool(recipe.data, working_size, validation=True, progress=sink)
        card["metrics"] = {"synthetic_val": railmask_iou(model, val.images, val.masks)}
        card["metrics"]["synthetic_val"]["seed"] = recipe.data.val_seed
    return model, card


def railmask_iou(
    model, images, masks, batch_size: int = 8, long_side: int | None = None
) -> dict[str, float]:
    """Pooled rail IoU at P(rail) >= 0.5 and in generous mode, plus the generous mode's recall.

    Args:
        model: a ``railmask_unet``.
        images: (N, h, w, 3) uint8, or a sequence of (h_i, w_i, 3) uint8 frames of any sizes
            (batched where neighbours share a size).
        masks: the matching (h_i, w_i) uint8 {0, 1} rail masks.
        batch_size: frames per forward pass.
        long_side: the long side in px the network runs at (`RailMaskNet.forward`); None: its
            working size (training validation on working-size frames).
    """
    from itertools import groupby

    import numpy as np
    import torch

    from core.detect.railmask import mask_from_probability
    from core.models.preprocess import preprocess

    model.eval()
    counts = {"inter": 0, "union": 0, "g_inter": 0, "g_union": 0, "target": 0}
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            chunk = images[start : start + batch_size]
            # Runs of neighbours with one size go through the network together.
            batches = [np.stack(list(run)) for _, run in groupby(chunk, key=np.shape)]
            probability = []
            for batch in batches:
                logits = model(preprocess(batch), long_side)
                probability.extend(torch.softmax(logits.float(), dim=1)[:, 1].numpy())
            for p, target in zip(probability, masks[start : start + batch_size], strict=True):
                target = np.asarray(target).astype(bool)
                plain = p >= 0.5
                generous = mask_from_probability(p, generous=True).astype(bool)
                counts["inter"] += int(np.sum(plain & target))
                counts["union"] += int(np.sum(plain | target))
                counts["g_inter"] += int(np.sum(generous & target))
                counts["g_union"] += int(np.sum(generous | target))
                counts["target"] += int(np.sum(target))
    return {
        "iou": round(counts["inter"] / max(1, counts["union"]), 4),
        "iou_generous": round(counts["g_inter"] / max(1, counts["g_union"]), 4),
        "recall_generous": round(counts["g_inter"] / max(1, counts["target"]), 4),
        "n": int(len(images)),
    }
