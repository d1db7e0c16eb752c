"""`python -m core score`: write NAME_score.npy anomaly maps for an image or a folder.

Each map is (H, W) float32 in [0, 1] at the image's own size, 1 = anomalous, NOT masked by the
rail mask, so another implementation's maps can be compared pixel for pixel and evaluated with
`python -m core evaluate --scores DIR`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from core.io.weights import DEFAULT_DETECTOR

SKIPPED_SUFFIXES = ("_mask.png", "_obstacle.png")


def add_weights_arguments(parser: argparse.ArgumentParser) -> None:
    """--weights / --untrained / --threads / --device, shared by score, evaluate, detect, bench."""
    parser.add_argument(
        "--weights",
        default=DEFAULT_DETECTOR,
        help="detector: a weights name (local_rf21, patchdiff_gan_hist, ...), ae_mse_error / "
        f"ae_ssim_error, or a .safetensors file with its .json card (default {DEFAULT_DETECTOR})",
    )
    parser.add_argument(
        "--untrained",
        action="store_true",
        help="use a randomly initialised patchclass_k21 instead of --weights (timing, smoke tests)",
    )
    add_compute_arguments(parser)


def add_compute_arguments(parser: argparse.ArgumentParser) -> None:
    """--threads / --device (read by `set_threads` and the model loaders)."""
    parser.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)"
    )
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")


def set_threads(args: argparse.Namespace) -> None:
    """Apply --threads to torch (None keeps torch's choice)."""
    import torch

    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)


def detector_from_args(args: argparse.Namespace):
    """Build the LocalDetector the arguments name, after setting the torch thread count."""
    from core.detect.pipeline import LocalDetector

    set_threads(args)
    if args.untrained:
        return LocalDetector.untrained(device=args.device)
    from core.detect.reconstruction import detector_from_weights

    return detector_from_weights(args.weights, device=args.device)


def input_images(source: Path) -> list[Path]:
    """One image, or the images of a folder without its *_mask.png / *_obstacle.png files."""
    from core.io.images import ImageError, list_images

    if source.is_dir():
        images = list_images(source, exclude_suffixes=SKIPPED_SUFFIXES)
        if not images:
            raise ImageError(f"{source}: no images found")
        return images
    if not source.is_file():
        raise FileNotFoundError(f"{source}: no such image or folder")
    return [source]


def mask_beside(image_path: Path) -> Path | None:
    """NAME_mask.png next to NAME.<ext>, if present (folder format)."""
    candidate = image_path.with_name(f"{image_path.stem}_mask.png")
    return candidate if candidate.is_file() else None


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "score",
        help="write NAME_score.npy anomaly maps",
        description=__doc__.splitlines()[0],
    )
    add_weights_arguments(parser)
    parser.add_argument("--input", required=True, type=Path, help="an image or a folder of images")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument(
        "--propose",
        action="store_true",
        help="for frames larger than a crop without NAME_mask.png, propose a rail mask",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.detect.pipeline import propose_rail_mask
    from core.io.images import read_image, read_mask, write_npy

    images = input_images(args.input)
    detector = detector_from_args(args)
    args.out.mkdir(parents=True, exist_ok=True)
    for i, path in enumerate(images, start=1):
        image = read_image(path)
        mask_path = mask_beside(path)
        mask = None
        if not detector.is_crop_sized(image.shape):
            if mask_path is not None:
                mask = read_mask(mask_path, expected_shape=image.shape[:2])
            elif args.propose:
                mask = propose_rail_mask(image)
            else:
                raise ValueError(
                    f"{path}: a {image.shape[1]}x{image.shape[0]} frame needs {path.stem}_mask.png "
                    "beside it to place the crops (or pass --propose)"
                )
        anomaly, coverage, _ = detector.anomaly_map(image, mask)
        write_npy(args.out / f"{path.stem}_score.npy", anomaly.astype("float32", copy=False))
        print(f"[{i}/{len(images)}] {path.name}: covered {coverage.mean():.0%}")
    return 0
