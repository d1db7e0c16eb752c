"""``python -m core data ...``: generate and convert datasets.

Sub-commands:
    synth    full world frames (NAME.png, NAME_mask.png, NAME.json; --obstacles: an evaluation set)
    crops    obstacle-free 224 rail crops: from the world (training positives) or from RailSem19
    fishy    FishyRails evaluation crops (obstacle crops + clean twins): world, or RailSem19 + VOC
    preview  a contact sheet of world scenes with their rail masks
    stats    image statistics of a folder-format set's clean crops vs real footage
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from core.cli import size_type

_size = size_type(minimum=64)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _add_workers(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--workers",
        type=_positive,
        default=None,
        help="processes for world frames (default: the usable CPUs, at most 8); the output "
        "does not depend on it",
    )


def _workers(args: argparse.Namespace) -> int:
    from core.data.parallel import default_workers

    return args.workers or default_workers()


def _add_world_style(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--world-style",
        choices=("train", "heldout"),
        default="train",
        help="world scenes: 'train' (the training world) or 'heldout' (every scene draws the "
        "held-out ballast palette, embedded surface and weather; docs/DESIGN.md)",
    )


def register(subparsers) -> None:
    parser = subparsers.add_parser("data", help="generate world data, FishyRails sets and crops")
    sub = parser.add_subparsers(dest="data_command", metavar="SUBCOMMAND", required=True)

    synth = sub.add_parser("synth", help="full world frames with rail masks and JSON records")
    synth.add_argument("--out", type=Path, required=True)
    synth.add_argument("--n", type=_positive, default=16)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--size", type=_size, default=(1920, 1080), help="WxH, default 1920x1080")
    _add_world_style(synth)
    synth.add_argument(
        "--obstacles",
        type=_fraction,
        default=0.0,
        metavar="FRACTION",
        help="paste one obstacle on the main track of this fraction of the frames and write "
        "NAME.txt / NAME_obstacle.png: a whole-frame evaluation set for `core evaluate` "
        "(default 0: plain frames)",
    )
    synth.set_defaults(func=run, action="synth")

    crops = sub.add_parser("crops", help="obstacle-free rail crops (world, or --railsem19 ROOT)")
    crops.add_argument("--out", type=Path, required=True)
    crops.add_argument("--railsem19", type=Path, default=None, help="RailSem19 folder")
    crops.add_argument("--n", type=_positive, default=1000, help="world crops to write")
    crops.add_argument("--seed", type=int, default=0)
    crops.add_argument("--size", type=_size, default=(1920, 1080))
    crops.add_argument("--start", default="rs00000", help="first RailSem19 frame name")
    crops.add_argument("--end", default="rs07499", help="last RailSem19 frame name")
    crops.add_argument("--max-frames", type=_positive, default=None)
    crops.add_argument(
        "--per-scene", type=_positive, default=4, help="at most this many world crops per frame"
    )
    _add_workers(crops)
    crops.set_defaults(func=run, action="crops")

    fishy = sub.add_parser("fishy", help="FishyRails crops: obstacle crops + their clean twins")
    fishy.add_argument("--out", type=Path, required=True)
    fishy.add_argument("--n", type=_positive, default=200, help="obstacle crops (world)")
    fishy.add_argument("--seed", type=int, default=123)
    fishy.add_argument("--size", type=_size, default=(1920, 1080))
    fishy.add_argument("--obstacles-per-frame", type=_positive, default=1)
    fishy.add_argument("--railsem19", type=Path, default=None, help="paste on RailSem19 frames")
    fishy.add_argument("--voc", type=Path, default=None, help="PascalVOC 2012 obstacle source")
    fishy.add_argument("--start", default="rs07500")
    fishy.add_argument("--end", default="rs08499")
    fishy.add_argument("--max-frames", type=_positive, default=None)
    fishy.add_argument(
        "--label-alpha",
        type=float,
        default=0.01,
        help="label a pixel obstacle where the pasted alpha exceeds this (seed rule 0.01, which "
        "includes the faint blurred rim; 0.5 labels what the eye sees as the object)",
    )
    _add_world_style(fishy)
    fishy.add_argument(
        "--crop-scale",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        default=(0.7, 2.4),
        help="world crops: side = the seed's 2 d times a factor drawn log-uniform in [LOW, HIGH] "
        "(default 0.7 2.4, close-ups to wide crops as in real footage; 1 1 = the seed's rule)",
    )
    _add_workers(fishy)
    fishy.set_defaults(func=run, action="fishy")

    preview = sub.add_parser("preview", help="contact sheet of world scenes with masks overlaid")
    preview.add_argument("--out", type=Path, required=True, help="PNG file")
    preview.add_argument("--n", type=_positive, default=48)
    preview.add_argument(
        "--seed", type=int, default=0, help="first scene seed (tiles: S, S+1, ...)"
    )
    preview.set_defaults(func=run, action="preview")

    stats = sub.add_parser(
        "stats", help="brightness, contrast, colour, sharpness, rail coverage: world vs real crops"
    )
    stats.add_argument("--data", type=Path, required=True, help="folder-format set")
    stats.add_argument("--json", type=Path, default=None, help="write the figures here")
    stats.set_defaults(func=run_stats)


def _number(value: float) -> str:
    return f"{value:.3f}" if abs(value) < 1.0 else f"{value:.2f}"


def run_stats(args: argparse.Namespace) -> int:
    from core.world.stats import QUANTILES, REAL_FOOTAGE_QUANTILES, compare_ranges, folder_quantiles

    measured = folder_quantiles(args.data)
    ranges = compare_ranges(measured.quantiles)
    labels = " / ".join(f"{q}" for q in QUANTILES)
    print(f"{args.data}: {measured.n} obstacle-free crops (quantiles {labels} %)")
    print(f"{'statistic':<10} {'world':<40} {'real':<40} contains")
    for row in ranges:
        world = " / ".join(_number(v) for v in measured.quantiles[row.statistic])
        real = " / ".join(_number(v) for v in REAL_FOOTAGE_QUANTILES[row.statistic])
        print(f"{row.statistic:<10} {world:<40} {real:<40} {'yes' if row.contains else 'no'}")
    contained = sum(row.contains for row in ranges)
    print(f"the world's 5-95 % range contains the real one for {contained} of {len(ranges)}")
    if args.json is not None:
        from core.io.images import write_text

        report = {
            "data": str(args.data),
            "n": measured.n,
            "skipped": measured.skipped,
            "quantiles": list(QUANTILES),
            "world": {k: list(v) for k, v in measured.quantiles.items()},
            "real": {k: list(v) for k, v in REAL_FOOTAGE_QUANTILES.items()},
            "ranges": {
                row.statistic: {
                    "world": list(row.world),
                    "real": list(row.real),
                    "contains": row.contains,
                }
                for row in ranges
            },
            "all_contained": contained == len(ranges),
        }
        write_text(args.json, json.dumps(report, indent=2, sort_keys=True) + "\n")
    return 0


def run(args: argparse.Namespace) -> int:
    from core.data import synth

    if args.action == "synth":
        stats = synth.write_synth_frames(
            args.out,
            args.n,
            args.seed,
            size=args.size,
            world_style=args.world_style,
            obstacle_fraction=args.obstacles,
        )
    elif args.action == "crops":
        if args.railsem19 is not None:
            stats = synth.write_railsem19_crops(
                args.railsem19,
                args.out,
                start=args.start,
                end=args.end,
                max_frames=args.max_frames,
            )
        else:
            paths = synth.write_world_crops(
                args.out,
                args.n,
                args.seed,
                size=args.size,
                max_per_frame=args.per_scene,
                workers=_workers(args),
            )
            stats = {"crops": len(paths)}
    elif args.action == "fishy":
        from core.data.fishyrails import PasteConfig

        if not 0.0 <= args.label_alpha < 1.0:
            raise ValueError(f"--label-alpha must be in [0, 1), got {args.label_alpha}")
        config = PasteConfig(label_alpha=args.label_alpha)
        if args.railsem19 is not None:
            stats = synth.write_fishy_railsem19(
                args.railsem19,
                args.out,
                voc=args.voc,
                seed=args.seed,
                start=args.start,
                end=args.end,
                obstacles_per_frame=args.obstacles_per_frame,
                max_frames=args.max_frames,
                config=config,
            ).to_json()
        else:
            if args.voc is not None:
                from core.world.obstacles import ObstacleBank

                bank = ObstacleBank.from_voc(args.voc)
            else:
                bank = None
            stats = synth.write_fishy(
                args.out,
                args.n,
                args.seed,
                obstacles_per_frame=args.obstacles_per_frame,
                size=args.size,
                bank=bank,
                config=config,
                workers=_workers(args),
                world_style=args.world_style,
                crop_scale=tuple(args.crop_scale),
            ).to_json()
    elif args.action == "preview":
        from core.io.images import write_png
        from core.world.preview import contact_sheet

        # Tile i is scene seed S + i, so any tile can be re-rendered alone with sample_scene(S + i).
        sheet = contact_sheet(list(range(args.seed, args.seed + args.n)))
        write_png(args.out, sheet)
        stats = {"sheet": str(args.out), "n": args.n}
    else:  # pragma: no cover - argparse restricts the choices
        raise ValueError(f"unknown data command {args.action!r}")
    summary = {k: v for k, v in stats.items() if not isinstance(v, (list, dict))}
    print(json.dumps(summary, sort_keys=True))
    return 0
