"""``python -m core train RECIPE.toml [key=value ...]``: data -> fit -> weights + card.

The recipe says everything (see `core.config`); ``key=value`` overrides change single fields
(``train.steps=200``), and the card records the resolved config and the overrides. Generated data
is cached under ``.cache/railsight/``; the run folder (``runs/NAME`` by default) holds
``metrics.jsonl`` and a checkpoint, so an interrupted run resumes where it stopped. The work
itself is `core.train.run.train_recipe`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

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
    parser.add_argument(
        "--validate-only",
        action="store_true",
        help="train nothing: rerun the validation and default (K, θ) of the weights at --out "
        "(default the shipped ones) as the recipe's [eval] now says, and rewrite their card",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.config import load_recipe
    from core.train.run import (
        ProgressSink,
        TrainOptions,
        recipe_reference,
        revalidate,
        train_recipe,
    )

    recipe = load_recipe(args.recipe, args.overrides)
    name = recipe.recipe.name
    out = args.out or REPO_ROOT / "weights_recipes" / f"{name}.safetensors"
    if args.validate_only:
        card = revalidate(
            recipe,
            out,
            run_dir=args.run_dir or REPO_ROOT / "runs" / f"{name}_validation",
            sink=ProgressSink(args.progress, args.quiet),
            recipe_reference=recipe_reference(args.recipe),
            overrides=tuple(args.overrides),
        )
        print(json.dumps({k: card[k] for k in ("metrics", "localise")}, indent=2))
        return 0
    card = train_recipe(
        recipe,
        out,
        run_dir=args.run_dir or REPO_ROOT / "runs" / name,
        sink=ProgressSink(args.progress, args.quiet),
        options=TrainOptions(
            resume=not args.no_resume, progress_bar=not args.quiet, evaluate=not args.no_eval
        ),
        recipe_reference=recipe_reference(args.recipe),
        overrides=tuple(args.overrides),
    )
    summary = {k: card[k] for k in ("metrics", "localise", "train_time_s") if k in card}
    print(json.dumps(summary, indent=2))
    return 0
