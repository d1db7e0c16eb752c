"""`python -m core detect`: detect obstacles in one image and write the overlay, map and JSON.

Writes NAME_overlay.png (thresholded density, boxes, centroids), NAME_anomaly.npy (full-frame
map, float32), NAME_anomaly.png (black railway, white anomaly, grey ignored) and
NAME_detections.json (regions, centroid, found, K_d, θ, mask source, weights).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from core.cli.score import add_weights_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "detect", help="detect obstacles in one image", description=__doc__.splitlines()[0]
    )
    add_weights_arguments(parser)
    parser.add_argument("image", type=Path, help="an RGB image: a 224 crop or a full frame")
    parser.add_argument(
        "--mask", type=Path, default=None, help="rail mask (0/1 or 0/255); default: proposed"
    )
    parser.add_argument("--k", type=int, default=None, help="density kernel K_d (card default)")
    parser.add_argument("--theta", type=float, default=None, help="threshold θ (card default)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core import viz
    from core.cli.score import detector_from_args
    from core.detect.pipeline import detect
    from core.io.images import read_image, read_mask, write_npy, write_png, write_text

    image = read_image(args.image)
    mask = None if args.mask is None else read_mask(args.mask, expected_shape=image.shape[:2])
    detector = detector_from_args(args)
    result = detect(image, mask, weights=detector, density_kernel=args.k, threshold=args.theta)
    stem = args.image.stem
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_png(out / f"{stem}_overlay.png", viz.detection_overlay(image, result.localisation))
    write_npy(out / f"{stem}_anomaly.npy", result.score.anomaly_map)
    visual = viz.anomaly_visual(
        result.score.anomaly_map, result.score.rail_mask, result.score.coverage
    )
    write_png(out / f"{stem}_anomaly.png", visual)
    report = result.to_json() | {"image": str(args.image)}
    write_text(out / f"{stem}_detections.json", json.dumps(report, indent=1) + "\n")
    loc = result.localisation
    where = f" at {loc.centroid_xy}" if loc.found else ""
    print(
        f"{args.image.name}: {'obstacle' if loc.found else 'nothing'} found{where} "
        f"({len(loc.regions)} regions, max density {loc.max_density:.3f}, "
        f"K_d={result.density_kernel}, θ={result.threshold:.2f}, mask {result.score.mask_source})"
    )
    return 0
