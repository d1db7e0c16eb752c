"""`python -m core robustness`: a detector's metrics under a fixed, seeded list of corruptions.

With local-detector weights (e.g. local_rf21) the data is a folder-format crop set and each row
gives AUROC, F1 and the clean-crop figures (`core.robustness.robustness_report`); with
``--weights railmask`` (or any rail-mask card) the data is a folder of full frames with their
exact NAME_mask.png (``python -m core data synth``) and each row gives the proposer's IoU
(`core.robustness.railmask_report`). ``--list`` prints the corruptions and their parameters.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from core.calibrate import DEFAULT_CROPS, MAX_CROPS, MIN_CROPS
from core.cli.score import add_weights_arguments, set_threads


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "robustness",
        help="metrics under a fixed list of image corruptions (white balance, blur, JPEG, ...)",
        description=__doc__.splitlines()[0],
    )
    add_weights_arguments(parser)
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        help="folder-format crop set (local weights) or full frames with NAME_mask.png (railmask)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    parser.add_argument(
        "--limit", type=int, default=None, help="use only N images, spread evenly over the folder"
    )
    parser.add_argument(
        "--corruptions",
        type=_names,
        default=None,
        help="comma-separated corruption names to run (default: all; see --list)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random corruptions")
    parser.add_argument(
        "--calibrate",
        type=Path,
        default=None,
        metavar="DIR",
        help="local weights: before each corruption, calibrate the detector to DIR's "
        "obstacle-free crops under that corruption (`core calibrate`; DIR: another "
        "folder-format set)",
    )
    parser.add_argument(
        "--calibrate-crops",
        type=int,
        default=DEFAULT_CROPS,
        help=f"crops of --calibrate DIR to use, spread evenly (default {DEFAULT_CROPS})",
    )
    parser.add_argument(
        "--list", action="store_true", help="print the corruptions and their parameters, then exit"
    )
    parser.set_defaults(func=run)


def _is_railmask(args: argparse.Namespace) -> bool:
    """True when --weights names rail-mask weights (read from the card, no model built)."""
    from core.detect.reconstruction import ERROR_DETECTORS
    from core.io.weights import load_card

    if args.untrained or args.weights in ERROR_DETECTORS:
        return False
    return str(load_card(args.weights).get("model", "")).startswith("railmask")


def _calibration_crops(args: argparse.Namespace, is_railmask: bool):
    """The clean crops of --calibrate DIR (the detector is calibrated to them per corruption)."""
    from core.calibrate import footage_crops, read_footage

    if is_railmask:
        raise ValueError("--calibrate is for local detectors, not the rail-mask proposer")
    if not MIN_CROPS <= args.calibrate_crops <= MAX_CROPS:
        raise ValueError(
            f"--calibrate-crops must be {MIN_CROPS}-{MAX_CROPS}, got {args.calibrate_crops}"
        )
    if args.calibrate.resolve() == args.data.resolve():
        raise ValueError("--calibrate needs another set than --data (calibrate, then test)")
    frames = read_footage(args.calibrate, limit=args.calibrate_crops)
    return footage_crops(frames, args.calibrate_crops)


def run(args: argparse.Namespace) -> int:
    from core.io.images import write_text
    from core.robustness import (
        CORRUPTIONS,
        railmask_report,
        robustness_report,
        select_corruptions,
        spread_indices,
        table_header,
        table_row,
    )

    if args.list:
        width = max(len(c.name) for c in CORRUPTIONS)
        for corruption in CORRUPTIONS:
            print(f"{corruption.name:<{width}}  {corruption.description}")
        return 0
    if args.data is None:
        raise ValueError("--data DIR is required (a folder-format set, or frames for railmask)")
    if not args.data.is_dir():
        raise FileNotFoundError(f"{args.data}: no such data folder")
    select_corruptions(args.corruptions)  # fail on a bad name before loading anything
    spread_indices(1, args.limit)  # and on a bad --limit
    is_railmask = _is_railmask(args)
    calibration = None
    if args.calibrate is not None:
        calibration = _calibration_crops(args, is_railmask)

    def print_row(name: str, entry: dict) -> None:
        print(table_row(name, entry), flush=True)

    start = time.perf_counter()
    if is_railmask:
        set_threads(args)
        print(f"weights {args.weights} (rail-mask proposer)  data {args.data}  seed {args.seed}")
        print(table_header("railmask"), flush=True)
        report = railmask_report(
            args.data,
            weights=args.weights,
            corruptions=args.corruptions,
            limit=args.limit,
            seed=args.seed,
            on_result=print_row,
        )
    else:
        from core.cli.score import detector_from_args
        from core.evaluate import card_grid

        detector = detector_from_args(args)
        calibrated = (
            "" if calibration is None else f"  calibrated per corruption on {args.calibrate}"
        )
        print(f"weights {detector.name}  data {args.data}  seed {args.seed}{calibrated}")
        print(table_header("local"), flush=True)
        # The card's own grid, so that every entry's f1_grid holds the card's default.
        kernels, thresholds = card_grid(getattr(detector, "card", None))
        report = robustness_report(
            detector,
            args.data,
            corruptions=args.corruptions,
            kernels=kernels,
            thresholds=thresholds,
            limit=args.limit,
            seed=args.seed,
            on_result=print_row,
            calibration=calibration,
        )
    seconds = time.perf_counter() - start
    report["seconds"] = round(seconds, 1)
    if calibration is not None:
        report["calibration_data"] = str(args.calibrate)
    setting = "" if is_railmask else f", default K_d={report['k']} θ={report['theta']:.2f}"
    runs = f"{report['n']} images x {len(report['corruptions'])} corruptions"
    print(f"{runs}{setting}; {seconds:.0f} s")
    if args.json is not None:
        write_text(args.json, json.dumps(report, indent=1, allow_nan=False) + "\n")
        print(f"report written to {args.json}")
    return 0
