"""``python -m core railmask IMAGE --out MASK.png``: propose a rail mask with the rail-mask net."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "railmask",
        help="propose a rail mask for an image (0/1 PNG)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("image", type=Path, help="input image (any size)")
    parser.add_argument("--out", type=Path, required=True, help="output mask PNG (values 0/1)")
    parser.add_argument(
        "--weights", default="railmask", help="shipped name or .safetensors path (default railmask)"
    )
    parser.add_argument(
        "--threshold", type=float, default=0.5, help="P(rail) threshold in (0, 1) (default 0.5)"
    )
    parser.add_argument(
        "--fill-gaps",
        action="store_true",
        help="close small gaps and fill holes (with the default threshold: the mask `core detect` "
        "looks in when no --mask is given)",
    )
    parser.add_argument(
        "--generous",
        action="store_true",
        help="seed-style generous mask (P(rail) >= 0.1, gaps closed, holes filled)",
    )
    parser.add_argument(
        "--visualize",
        action="store_true",
        help="also write OUT_vis.png (mask x 255) and OUT_prob.png (P(rail) x 255)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from core.detect.railmask import mask_from_probability, rail_probability
    from core.io.images import read_image, write_png

    image = read_image(args.image)
    probability = rail_probability(image, args.weights)
    mask = mask_from_probability(
        probability, args.threshold, fill_gaps=args.fill_gaps, generous=args.generous
    )
    write_png(args.out, mask)
    if args.visualize:
        stem = args.out.with_suffix("")
        write_png(f"{stem}_vis.png", mask * np.uint8(255))
        write_png(f"{stem}_prob.png", np.round(probability * 255).astype(np.uint8))
    print(f"{args.out}: {int(mask.sum())} rail pixels of {mask.size} ({mask.mean():.1%})")
    return 0
