"""``python -m core calibrate --weights W --frames DIR [--masks DIR | --propose] --out PATH``.

Calibrates a local detector to a camera from unlabelled footage (`core.calibrate`): crops cut along
the track of the frames, the network's BatchNorm statistics moved from the embedded world's crops
to theirs. No obstacle labels, no training; about a minute on a CPU. Crop-sized images
(a folder-format set, ``core data fishy``) are used whole and need no mask; full frames need their
rail mask (``NAME_mask.png``) or ``--propose``. Writes the weights and their card;
``--weights PATH.safetensors`` then works in every other command.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from core.calibrate import DEFAULT_CROPS, MAX_CROPS, MIN_CROPS
from core.cli.adapt import add_mask_source_arguments
from core.cli.score import add_weights_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="calibrate a local detector to your camera from unlabelled frames (no training)",
        description=__doc__.splitlines()[0],
    )
    add_weights_arguments(parser)
    parser.add_argument("--frames", type=Path, required=True, help="folder of frames or crops")
    add_mask_source_arguments(parser)  # full frames only: crop-sized images need no mask
    parser.add_argument(
        "--crops",
        type=int,
        default=DEFAULT_CROPS,
        help=f"crops to measure, spread over the footage ({MIN_CROPS}-{MAX_CROPS}, default "
        f"{DEFAULT_CROPS})",
    )
    parser.add_argument("--out", type=Path, required=True, help="weights to write (.safetensors)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.calibrate import calibrate_detector, footage_crops, read_footage, save_calibrated
    from core.cli.score import detector_from_args

    if not MIN_CROPS <= args.crops <= MAX_CROPS:
        raise ValueError(f"--crops must be {MIN_CROPS}-{MAX_CROPS}, got {args.crops}")
    if args.out.suffix != ".safetensors":
        raise ValueError(f"--out must be a .safetensors path, got {args.out}")
    start = time.perf_counter()
    frames = read_footage(args.frames, args.masks, propose=args.propose, limit=args.crops)
    target = footage_crops(frames, args.crops)
    detector = detector_from_args(args)
    calibrated = calibrate_detector(detector, target, source=str(args.frames))
    path = save_calibrated(calibrated, args.out)
    summary = {
        "weights": str(path),
        "base": detector.name,
        "frames": len(frames),
        **calibrated.card["calibration"],
        "seconds": round(time.perf_counter() - start, 1),
    }
    print(json.dumps(summary, indent=2))
    return 0
