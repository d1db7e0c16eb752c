"""`python -m core probe`: P("not railway") inside flat coloured squares pasted on the rails.

Uses the obstacle-free crops of a folder-format set (e.g. the clean twins of `data fishy`); see
`core.probe` for what the figures mean.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from core.cli.score import add_weights_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "probe",
        help="does the detector see flat coloured squares on the rails?",
        description=__doc__.splitlines()[0],
    )
    add_weights_arguments(parser)
    parser.add_argument("--data", required=True, type=Path, help="folder-format data set")
    parser.add_argument("--n", type=int, default=20, help="obstacle-free crops to use")
    parser.add_argument("--side", type=int, default=40, help="square side in px")
    parser.add_argument("--seed", type=int, default=0, help="seed of the square positions")
    parser.add_argument("--json", type=Path, default=None, help="write the result here")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.cli.score import detector_from_args
    from core.data.folder import FolderDataset
    from core.io.images import write_text
    from core.probe import flat_patch_probe

    if args.n < 1 or args.side < 8:
        raise ValueError("--n must be >= 1 and --side >= 8")
    detector = detector_from_args(args)
    result = flat_patch_probe(
        detector, FolderDataset(args.data), side=args.side, n_images=args.n, seed=args.seed
    )
    result["weights"] = "untrained" if args.untrained else str(args.weights)
    print(f"P(not railway) inside a flat {args.side} px square, {result['n_images']} crops")
    print(f"  rail pixels of the unmodified crops: {result['rail']:.2f}")
    for name, value in result["colours"].items():
        print(f"  {name:<11} {value:.2f}")
    if args.json is not None:
        write_text(args.json, json.dumps(result, indent=1) + "\n")
        print(f"written to {args.json}")
    return 0
