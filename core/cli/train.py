"""``python -m core train RECIPE.toml [key=value ...]``: data -> fit -> weights + card.

The recipe says everything (see `core.config`); ``key=value`` overrides change single fields
(``train.steps=200``), and the card records the resolved config and the overrides. Generated data
is cached under ``.cache/railsight/``; the run folder (``runs/NAME`` by default) holds
``metrics.jsonl`` and a checkpoint, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train weights from a recipe (weights_recipes/NAME.toml)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument(
        "recipe", type=Path, help="recipe TOML, e.g. weights_recipes/local_rf21.toml"
    )
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="dotted overrides, e.g. train.steps=200"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="weights file (default weights_recipes/NAME.safetensors)",
    )
    parser.add_argument("--run-dir", type=Path, default=None, help="run folder (default runs/NAME)")
    parser.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument(
        "--progress", type=Path, default=None, help="append JSON progress lines to this file"
    )
    parser.add_argument("--no-eval", action="store_true", help="skip the validation metrics")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


class _ProgressSink:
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


def run(args: argparse.Namespace) -> int:
    import torch

    from core.config import load_recipe, to_dict

    recipe = load_recipe(args.recipe, args.overrides)
    torch.set_num_threads(recipe.train.threads)
    name = recipe.recipe.name
    out_path = args.out or REPO_ROOT / "weights_recipes" / f"{name}.safetensors"
    run_dir = args.run_dir or REPO_ROOT / "runs" / name
    sink = _ProgressSink(args.progress, args.quiet)
    began = time.perf_counter()
    if recipe.recipe.kind == "patchclass":
        model, card = train_patchclass(recipe, run_dir, sink, args)
    else:
        model, card = train_railmask(recipe, run_dir, sink, args)
    card = {
        "name": out_path.stem,
        "recipe": _recipe_reference(args.recipe),
        "resolved_config": to_dict(recipe),
        "overrides": list(args.overrides),
        "seed": recipe.recipe.seed,
        "description": recipe.recipe.description,
        **card,
        "total_time_s": round(time.perf_counter() - began, 1),
    }
    from core.io.weights import save_weights

    save_weights(model, card, out_path)
    sink({"phase": "done", "message": f"wrote {out_path} and {out_path.with_suffix('.json').name}"})
    summary = {k: card[k] for k in ("metrics", "localise", "train_time_s") if k in card}
    print(json.dumps(summary, indent=2))
    return 0


def _recipe_reference(path: Path) -> str:
    resolved = path.resolve()
    return str(resolved.relative_to(REPO_ROOT)) if resolved.is_relative_to(REPO_ROOT) else str(path)


def _build_model(recipe, seed: int):
    import torch

    from core.models import create_model

    # Model initialisation is the one torch draw before `fit` seeds torch itself.
    torch.manual_seed(seed)
    return create_model(recipe.model.name, **recipe.model.overrides)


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


def _fit(recipe, step, batches, run_dir: Path, sink, args):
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
        resume=not args.no_resume,
        progress=lambda line: sink({"phase": "train", **line}),
        log_every=train.log_every,
        progress_bar=not args.quiet,
        run_key=hashlib.sha256(json.dumps(to_dict(recipe), sort_keys=True).encode()).hexdigest(),
    )


def train_patchclass(recipe, run_dir: Path, sink, args) -> tuple[Any, dict[str, Any]]:
    """Train a local (PatchClass) net; validate on a held-out FishyRails set for (K, θ)."""
    from core.train.data import PatchBatches, prepare_patch_pools
    from core.train.steps import PatchClassStep

    train = recipe.train
    pools = prepare_patch_pools(recipe.data, progress=sink)
    model = _build_model(recipe, recipe.recipe.seed)
    optimizer = _optimizer(model, train)
    step = PatchClassStep(model, optimizer, precision=train.precision)
    batches = PatchBatches(
        pools, recipe.sampling, recipe.augment, train.batch_size, recipe.recipe.seed
    )
    result = _fit(recipe, step, batches, run_dir, sink, args)
    card: dict[str, Any] = {
        "data": {**pools.description, "sub_crop": recipe.sampling.sub_crop},
        "train_time_s": round(result.train_time_s, 1),
        "train_final": result.final_metrics,
        "throughput": _throughput(
            result, train.batch_size, recipe.sampling.sub_crop, step.precision
        ),
        "metrics": {},
    }
    if not args.no_eval:
        metrics, localise = validate_local(model, recipe, run_dir, sink)
        card["metrics"] = metrics
        if localise is not None:
            card["localise"] = localise
    return model, card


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


def validate_local(model, recipe, run_dir: Path, sink) -> tuple[dict, dict | None]:
    """FishyRails validation (seed disjoint from training) -> metrics and default (K, θ).

    Integration point: `core.data.synth.write_fishy`, `core.detect.pipeline.LocalDetector`,
    `core.evaluate.evaluate_folder` / `best_setting` (other engineers' modules). If any is
    missing, training still succeeds and the card says why it has no metrics.
    """
    try:
        from core.data.synth import write_fishy
        from core.detect.pipeline import LocalDetector
        from core.evaluate import best_setting, evaluate_folder
    except ImportError as err:
        sink({"phase": "eval", "message": f"validation skipped: {err}"})
        return {"fishy_val": {"skipped": f"missing module: {err}"}}, None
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
    sink({"phase": "eval", "message": "evaluating on the validation set"})
    detector = LocalDetector(model.eval(), {"model": getattr(model, "model_name", "")})
    report = evaluate_folder(
        detector,
        folder / "set",
        kernels=recipe.eval.kernels,
        thresholds=recipe.eval.thresholds,
        progress=lambda i, n: sink({"phase": "eval", "done": i, "total": n}),
    )
    kernel, threshold = best_setting(report)
    keys = ("auroc", "ap", "fpr95", "f1_best", "k_best", "theta_best", "n", "n_pos")
    metrics = {"fishy_val": {"seed": data.val_seed, **{k: report.get(k) for k in keys}}}
    (run_dir / "val_report.json").write_text(json.dumps(report, indent=2), encoding="utf-8")
    return metrics, {"density_kernel": int(kernel), "threshold": float(threshold)}


def train_railmask(recipe, run_dir: Path, sink, args) -> tuple[Any, dict[str, Any]]:
    """Train the rail-mask proposer; the card holds the IoU on held-out synthetic frames."""
    from core.train.data import RailMaskBatches, prepare_frame_pool
    from core.train.steps import RailMaskStep

    train = recipe.train
    model = _build_model(recipe, recipe.recipe.seed)
    working_size = model.config.working_size
    pool = prepare_frame_pool(recipe.data, working_size, progress=sink)
    optimizer = _optimizer(model, train)
    step = RailMaskStep(model, optimizer, precision=train.precision)
    batches = RailMaskBatches(
        pool,
        recipe.augment,
        train.batch_size,
        recipe.recipe.seed,
        obstacle_fraction=recipe.data.obstacle_fraction,
    )
    result = _fit(recipe, step, batches, run_dir, sink, args)
    card: dict[str, Any] = {
        "data": pool.description,
        "train_time_s": round(result.train_time_s, 1),
        "train_final": result.final_metrics,
        "throughput": _throughput(result, train.batch_size, working_size, step.precision),
        "metrics": {},
    }
    if not args.no_eval:
        val = prepare_frame_pool(recipe.data, working_size, validation=True, progress=sink)
        card["metrics"] = {"synthetic_val": railmask_iou(model, val.images, val.masks)}
        card["metrics"]["synthetic_val"]["seed"] = recipe.data.val_seed
    return model, card


def railmask_iou(model, images, masks, batch_size: int = 8) -> dict[str, float]:
    """Pooled rail IoU at P(rail) >= 0.5 and in generous mode, plus the generous mode's recall.

    Shapes:
        images: (N, h, w, 3) uint8; masks: (N, h, w) uint8 {0, 1}.
    """
    import numpy as np
    import torch

    from core.detect.railmask import mask_from_probability
    from core.models.preprocess import preprocess

    model.eval()
    counts = {"inter": 0, "union": 0, "g_inter": 0, "g_union": 0, "target": 0}
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            logits = model(preprocess(images[start : start + batch_size]))
            probability = torch.softmax(logits.float(), dim=1)[:, 1].numpy()
            for p, target in zip(probability, masks[start : start + batch_size], strict=True):
                target = target.astype(bool)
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
