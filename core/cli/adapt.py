"""``python -m core adapt --frames DIR [--masks DIR | --propose] --out PATH.safetensors``.

Fine-tunes a local detector on a line's own obstacle-free frames (`core.adapt`): ROI crops along
the track of each frame's rail mask, synthetic obstacles pasted onto them, a small part of the
embedded world mixed in; (K, θ) is picked on held-out frames, and the card beside the weights
holds the before/after table on them. The recipe that made the weights is written beside them
too (``PATH.toml``); ``--weights PATH.safetensors`` then works in every other command.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.adapt import ANCHOR
from core.io.weights import DEFAULT_DETECTOR


def add_mask_source_arguments(parser: argparse.ArgumentParser) -> None:
    """--masks DIR | --propose: where the rail masks of --frames come from (adapt, calibrate)."""
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--masks",
        type=Path,
        default=None,
        help="folder of NAME_mask.png (0/1 or 0/255); default: the frames' folder",
    )
    source.add_argument(
        "--propose",
        action="store_true",
        help="propose the rail masks that are missing (rail-mask proposer)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "adapt",
        help="fine-tune a local detector on your own line's frames (+ rail masks)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("--frames", type=Path, required=True, help="folder of NAME.png frames")
    add_mask_source_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="weights to write (.safetensors)")
    parser.add_argument(
        "--base",
        default=DEFAULT_DETECTOR,
        help=f"weights to start from (default {DEFAULT_DETECTOR})",
    )
    parser.add_argument(
        "--ensemble",
        action="append",
        default=[],
        metavar="WEIGHTS",
        help="also adapt these local weights (repeatable) and average their maps with the "
        "base's, e.g. --ensemble local_rf51 (one training per member); an ensemble given as "
        "--base (local_rf21_rf51) is adapted member by member",
    )
    parser.add_argument("--steps", type=int, default=800, help="fine-tuning steps")
    parser.add_argument("--lr", type=float, default=0.03, help="peak learning rate")
    parser.add_argument(
        "--anchor",
        type=float,
        default=ANCHOR,
        help=f"L2-SP strength toward the base weights (default {ANCHOR}; 0: plain fine-tuning)",
    )
    parser.add_argument(
        "--holdout", type=float, default=0.25, help="fraction of frames held out (K, θ; table)"
    )
    parser.add_argument("--variants", type=int, default=6, help="obstacle pastes per crop box")
    parser.add_argument(
        "--crop-scale",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        default=(0.7, 2.4),
        help="crop zoom range, as `core data fishy --crop-scale` (default 0.7 2.4)",
    )
    parser.add_argument(
        "--far-bias",
        type=float,
        default=0.0,
        help="draw obstacle feet in proportion to d^-P, d the rail distance (default 0: every "
        "image row alike; 1: log-uniform in distance)",
    )
    parser.add_argument(
        "--obstacles", default="", help="folder of RGBA cut-outs (PNG) pasted beside the bank's"
    )
    parser.add_argument(
        "--bank-size", type=int, default=200, help="procedural cut-outs drawn for the pastes"
    )
    parser.add_argument(
        "--no-world", action="store_true", help="train on the line's crops only (no world mix)"
    )
    parser.add_argument(
        "--railmask",
        action="store_true",
        help="also fine-tune the rail-mask proposer on the given masks (>= 20 frames)",
    )
    parser.add_argument("--railmask-steps", type=int, default=300, help="its fine-tuning steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--work-dir", type=Path, default=None, help="default: OUT.adapt/")
    parser.add_argument(
        "--progress", type=Path, default=None, help="append JSON progress lines to this file"
    )
    parser.add_argument("--quiet", action="store_true", help="no phase messages on stderr")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.adapt import AdaptSettings, adapt, ensemble_bases, read_line_frames, table
    from core.train.run import ProgressSink

    # An ensemble named as a base (local_rf21_rf51) is adapted member by member.
    bases = [base for name in (args.base, *args.ensemble) for base in ensemble_bases(name)]
    settings = AdaptSettings(
        out=args.out,
        base=bases[0],
        holdout=args.holdout,
        steps=args.steps,
        lr=args.lr,
        anchor=args.anchor,
        variants=args.variants,
        crop_scale=tuple(args.crop_scale),
        far_bias=args.far_bias,
        obstacles=args.obstacles,
        bank_size=args.bank_size,
        world=not args.no_world,
        seed=args.seed,
        threads=args.threads,
        work_dir=args.work_dir,
        railmask=args.railmask,
        railmask_steps=args.railmask_steps,
        ensemble=tuple(bases[1:]),
    )
    sink = ProgressSink(args.progress, args.quiet)
    frames = read_line_frames(args.frames, args.masks, propose=args.propose, progress=sink)
    result = adapt(frames, settings, progress=sink)
    rows = table(result.before, result.after)
    header = f"{'held-out frames':<16} {'AUROC':>6} {'F1_best':>8} {'(K, θ)':>12}"
    print(f"{header} {'picked':>12} {'F1':>6} {'flagged':>8} {'F1_def':>7} {'flagged':>8}")
    for row in rows:
        print(
            f"{row['weights']:<16} {_fmt(row['auroc'])} {_fmt(row['f1_best'], 8)} "
            f"{row['k_theta']:>12} {row['picked']:>12} {_fmt(row['f1_picked'])} "
            f"{_fmt(row['flagged_picked'], 8)} {_fmt(row['f1_default'], 7)} "
            f"{_fmt(row['clean_flagged'], 8)}"
        )
    proposer = result.card["adapt"].get("railmask") or {}
    if "after" in proposer:
        print(
            f"railmask IoU on held-out frames: {proposer['before']['iou']:.3f} -> "
            f"{proposer['after']['iou']:.3f} ({proposer['weights']}; "
            f"{'used' if result.card.get('proposer') else 'not used'} as this detector's proposer)"
        )
    elif proposer:
        print(f"railmask not fine-tuned: {proposer['skipped']}")
    print(json.dumps({"weights": str(result.weights), "table": rows}), file=sys.stderr)
    return 0


def _fmt(value, width: int = 6) -> str:
    return f"{value:{width}.3f}" if isinstance(value, (int, float)) else f"{'-':>{width}}"
