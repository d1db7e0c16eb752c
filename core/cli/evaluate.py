"""`python -m core evaluate`: pixel AUROC and (K_d, θ) F1 of a detector on a folder-format set.

Prints a summary and writes the report JSON (keys in docs/DESIGN.md "Evaluation report"). With
--scores DIR the anomaly maps are read from NAME_score.npy files instead of running a network, so
maps from any implementation are judged by the same protocol. A folder of full frames is scored in
crops along the track; --propose detects inside the proposed rail mask, as the app does for a photo
without one, and the summary counts false alarms in regions, the boxes a driver would see.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from core.cli.score import add_weights_arguments


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v.strip())


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v.strip())


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate", help="AUROC / F1 on a folder-format set", description=__doc__.splitlines()[0]
    )
    add_weights_arguments(parser)
    parser.add_argument("--data", required=True, type=Path, help="folder-format data set")
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    parser.add_argument("--progress", type=Path, default=None, help="append JSON progress lines")
    parser.add_argument("--scores", type=Path, default=None, help="folder of NAME_score.npy maps")
    parser.add_argument("--k", type=int, default=None, help="default K_d (else the card's)")
    parser.add_argument("--theta", type=float, default=None, help="default θ (else the card's)")
    parser.add_argument(
        "--kernels",
        type=_ints,
        default=None,
        help="K_d grid, comma separated (default: the card's [eval] grid, else 7,11,...,51)",
    )
    parser.add_argument(
        "--thresholds",
        type=_floats,
        default=None,
        help="θ grid, comma separated (default: the card's [eval] grid, else 0.05..0.95 step 0.05)",
    )
    parser.add_argument(
        "--gt",
        choices=("flag", "seed"),
        default="flag",
        help="ground truth: NAME.txt flag and box (default) or the seed's K_d-dependent 0.3 rule",
    )
    parser.add_argument(
        "--propose",
        nargs="?",
        const="filled",
        default=None,
        choices=("filled", "generous"),
        help="detect inside the rail mask the proposer draws for each image instead of "
        "NAME_mask.png: 'filled' (the default) is the mask the app uses for a photo without one "
        "(P(rail) >= 0.5, gaps filled), 'generous' the seed's (P(rail) >= 0.1); pixel metrics "
        "stay over NAME_mask.png, and the report adds the proposal's IoU",
    )
    parser.set_defaults(func=run)


def _progress_writer(path: Path | None):
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(done: int, total: int) -> None:
        with path.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps({"done": done, "total": total}) + "\n")

    return write


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def summary(report: dict) -> str:
    """A few human-readable lines of a report."""
    counts = report["counts_default"]
    lines = [
        f"weights {report['weights']}  data {report['data']}  gt {report['gt']}",
        f"images {report['n']}  positives {report['n_pos']}  "
        f"obstacle pixels {report['pixels']['obstacle']}",
        f"pixel AUROC {_fmt(report['auroc'])}  AP {_fmt(report['ap'])}  "
        f"FPR@95%TPR {_fmt(report['fpr95'])}",
        f"F1 at default K_d={report['k']} θ={report['theta']:.2f}: "
        f"{report['f1_default']:.4f}  (TP {counts['tp']} FP {counts['fp']} "
        f"FN {counts['fn']} TN {counts['tn']})",
        f"best F1 {report['f1_best']:.4f} at K_d={report['k_best']} θ={report['theta_best']:.2f}",
    ]
    regions = report.get("regions_default")
    if regions:
        lines.append(
            f"regions at default: false alarms per image {_fmt(regions['false_per_image'])} "
            f"(clean {_fmt(regions['false_per_clean_image'])}, most {regions['max_false']}); "
            f"clean images with one {_fmt(regions['clean_with_false'])}; "
            f"positives with a region on the obstacle {_fmt(regions['positives_hit'])}"
        )
    if report.get("mask_source") in ("proposed", "generous"):
        mode = " (the seed's generous mode)" if report["mask_source"] == "generous" else ""
        lines.append(f"rail masks proposed{mode}: mean IoU {_fmt(report.get('mask_iou'))}")
    groups = report.get("by_obstacle", {}).get("group", {})
    if groups:
        found = ", ".join(f"{name} {c['found']}/{c['n']}" for name, c in groups.items())
        lines.append(f"obstacles found at default: {found}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from core.evaluate import PrecomputedScores, card_grid, evaluate_folder
    from core.io.images import write_text

    if (args.k is None) != (args.theta is None):
        raise ValueError("give both --k and --theta, or neither (then the card's setting is used)")
    if args.propose and args.scores is not None:
        raise ValueError("--propose needs a detector to run; it does not work with --scores")
    if args.propose and args.gt != "flag":
        raise ValueError("--propose works with --gt flag (the seed rule reads NAME_mask.png)")
    if args.scores is not None:
        card = None
        name = ""
        if not args.untrained and args.weights:
            from core.io.weights import load_card

            try:
                card, name = load_card(args.weights), args.weights
            except FileNotFoundError:
                # Scores from elsewhere need no weights; the default setting falls back.
                print(f"note: no card for --weights {args.weights}; default K_d/θ from --k/--theta")
                print("      or the paper's PatchClass21 setting (11, 0.95)")
        detector = PrecomputedScores(args.scores, card, name=name)
    else:
        from core.cli.score import detector_from_args

        detector = detector_from_args(args)
    default = None if args.k is None else (args.k, args.theta)
    kernels, thresholds = card_grid(getattr(detector, "card", None))
    report = evaluate_folder(
        detector,
        args.data,
        kernels=args.kernels or kernels,
        thresholds=args.thresholds or thresholds,
        default=default,
        gt=args.gt,
        progress=_progress_writer(args.progress),
        mask_source={None: "given", "filled": "proposed", "generous": "generous"}[args.propose],
    )
    print(summary(report))
    if args.json is not None:
        write_text(args.json, json.dumps(report, indent=1, allow_nan=False) + "\n")
        print(f"report written to {args.json}")
    return 0
