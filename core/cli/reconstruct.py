"""`python -m core reconstruct`: write an auto-encoder's obstacle-free reconstructions as PNG.

``--weights`` names an auto-encoder (``ae_gan_hist``) or a detector that uses one
(``patchdiff_gan_hist``, ``ae_mse_error``). Each NAME.<ext> gives ``OUT/NAME_reconstruction.png``
at the image's own size (sides padded to a multiple of 32 for the network and cropped back). With
several ``--weights`` they go to ``OUT/WEIGHTS/NAME_reconstruction.png``, and ``--sheet`` puts the
input and each reconstruction side by side, one row per image, in one PNG. It prints each
auto-encoder's mean |x - x̂| (RGB / 255) over the images, beside the same error of a flat field of
each image's mean colour (what a reconstruction without any layout scores); ``--json`` keeps them.
The auto-encoders learnt 224 px crops along the track; a whole frame is out of their scale, so
images larger than ``--max-side`` are refused (cut crops first, e.g. ``python -m core data``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from core.cli.score import add_compute_arguments

DEFAULT_MAX_SIDE = 512


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reconstruct",
        help="write auto-encoder reconstructions as PNG",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument(
        "--weights",
        nargs="+",
        default=["ae_gan_hist"],
        help="auto-encoder(s), or detectors that use one (default ae_gan_hist)",
    )
    parser.add_argument(
        "--sheet",
        type=Path,
        default=None,
        help="also write a side-by-side sheet here (.png, or .jpg for a smaller file)",
    )
    parser.add_argument(
        "--json", type=Path, default=None, help="write the reconstruction errors here"
    )
    parser.add_argument("--input", required=True, type=Path, help="an image or a folder of images")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument(
        "--max-side",
        type=int,
        default=DEFAULT_MAX_SIDE,
        help=f"refuse images with a longer side, px (default {DEFAULT_MAX_SIDE})",
    )
    add_compute_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.cli.score import input_images, set_threads
    from core.detect.reconstruction import (
        flat_colour_l1,
        load_autoencoder,
        reconstruct_batch,
        reconstruction_l1,
    )
    from core.io.images import ImageError, read_image, write_png

    if args.max_side < 32:
        raise ValueError(f"--max-side must be >= 32 px, got {args.max_side}")
    set_threads(args)
    images = input_images(args.input)
    autoencoders = {name: load_autoencoder(name, device=args.device) for name in args.weights}
    folders = {
        name: args.out / name if len(autoencoders) > 1 else args.out for name in autoencoders
    }
    failed = 0
    rows = []
    errors: dict[str, list[float]] = {name: [] for name in autoencoders}
    flat: list[float] = []
    for i, path in enumerate(images, start=1):
        try:
            image = read_image(path)
        except ImageError as err:
            print(f"skipped {path.name}: {err}", file=sys.stderr)
            failed += 1
            continue
        if max(image.shape[:2]) > args.max_side:
            print(
                f"skipped {path.name}: {image.shape[1]}x{image.shape[0]} is larger than "
                f"--max-side {args.max_side} (the auto-encoder reconstructs crops)",
                file=sys.stderr,
            )
            failed += 1
            continue
        row = [(path.stem, image)]
        flat.append(flat_colour_l1(image))
        for name, loaded in autoencoders.items():
            reconstruction = reconstruct_batch(loaded.model, image[None], args.device)[0]
            folders[name].mkdir(parents=True, exist_ok=True)
            write_png(folders[name] / f"{path.stem}_reconstruction.png", reconstruction)
            row.append((name, reconstruction))
            errors[name].append(reconstruction_l1(image, reconstruction))
        rows.append(row)
        print(f"[{i}/{len(images)}] {path.name}", file=sys.stderr)
    if args.sheet is not None and rows:
        _write_sheet(args.sheet, rows)
    names = ", ".join(str(loaded.card.get("name")) for loaded in autoencoders.values())
    print(f"wrote {len(rows)} reconstruction(s) each with {names} to {args.out}")
    if rows:
        _report_errors(args.json, errors, flat, autoencoders)
    return 1 if failed else 0


def _report_errors(path: Path | None, errors, flat: list[float], autoencoders) -> None:
    """Print (and with ``--json`` write) the mean reconstruction error of each auto-encoder."""
    import json

    import numpy as np

    from core.io.images import write_text

    flat_mean = float(np.mean(flat))
    report = {
        "images": len(flat),
        "flat_colour_l1": flat_mean,
        "autoencoders": {
            name: {
                "weights": str(autoencoders[name].card.get("name")),
                "sha256": str(autoencoders[name].card.get("sha256")),
                "l1": float(np.mean(values)),
            }
            for name, values in errors.items()
        },
    }
    print(
        f"mean |x - x̂| over {len(flat)} image(s), RGB / 255 (each image's mean colour: "
        f"{flat_mean:.4f})"
    )
    for name, entry in report["autoencoders"].items():
        print(f"  {name}: {entry['l1']:.4f}")
    if path is not None:
        write_text(path, json.dumps(report, indent=1) + "\n")


def _write_sheet(path: Path, rows: list[list[tuple[str, object]]]) -> None:
    """One row per image: the input, then each auto-encoder's reconstruction (same-size images)."""
    from core.compare import Panel, sheet, sheet_png
    from core.io.images import write_bytes, write_jpeg

    shapes = {image.shape for row in rows for _, image in row}
    if len(shapes) != 1:
        raise ValueError("--sheet needs images of one size (e.g. a folder of 224 px crops)")
    grid = [
        [
            Panel(
                title,
                "input" if c == 0 else "reconstruction",
                "input" if c == 0 else "reconstruction",
                image,
            )
            for c, (title, image) in enumerate(row)
        ]
        for row in rows
    ]
    if path.suffix.lower() in (".jpg", ".jpeg"):  # a tenth of the PNG's size, for docs
        write_jpeg(path, sheet(grid), quality=90)
    else:
        write_bytes(path, sheet_png(grid))
    print(f"wrote the sheet {path}", file=sys.stderr)
