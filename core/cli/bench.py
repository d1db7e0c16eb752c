"""`python -m core bench`: time the detector's interactive and full-frame paths on this machine.

Measures, with the weights loaded: a K_d / θ change (localise + detection_overlay) on a 224 crop and
on a 1920x1080 frame (median of repeats); the first detection on a 224 crop (score + localise) warm
and cold (including the weights load); full-frame scoring time; the rail-mask proposal of that frame
(`--proposer`, the mask `detect` uses, warm, median); peak memory (process max RSS and
the tracemalloc peak of numpy buffers during the full-frame score). Prints a table, writes JSON.

With ``--train-step MODEL`` it times training steps of that registry model instead, the step its
recipes run (random batches of ``--batch-size`` x ``--sub-crop`` px at ``--precision``;
`core.train.steps.time_train_steps`).

With ``--memorise N --data DIR`` it asks whether the auto-encoder can learn N crops by heart: the
centre ``--sub-crop`` px of the first N images of a folder-format set, ``--steps`` steps of the
``ae_mse`` step at ``--lr``, mean |x - x̂| every ``--every`` steps against the flat mean-colour
bar (`core.train.steps.memorise_autoencoder`).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

from core.cli.score import add_weights_arguments

# K_d / θ settings cycled through, like a user dragging the sliders.
SETTINGS = ((11, 0.95), (21, 0.5), (7, 0.9), (35, 0.3), (15, 0.7))


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench", help="time detection on this machine", description=__doc__.splitlines()[0]
    )
    add_weights_arguments(parser)
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    parser.add_argument("--repeats", type=int, default=15, help="repeats per timed step")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic inputs")
    parser.add_argument(
        "--proposer",
        default="railmask",
        help="rail-mask proposer whose full-frame proposal is timed: a shipped name or a "
        ".safetensors file with its .json card (default railmask)",
    )
    parser.add_argument(
        "--train-step",
        metavar="MODEL",
        default=None,
        help="time training steps of this registry model (e.g. patchclass_k21) instead",
    )
    parser.add_argument(
        "--sub-crop", type=int, nargs="+", default=[64], help="training window sides, px"
    )
    parser.add_argument("--batch-size", type=int, default=24, help="training batch size")
    parser.add_argument(
        "--precision",
        default="auto",
        choices=("auto", "float32", "bfloat16"),
        help="training precision (auto: bfloat16 only where the CPU has it natively)",
    )
    memorise = parser.add_argument_group("--memorise: can the auto-encoder learn a few crops?")
    memorise.add_argument(
        "--memorise", type=int, metavar="N", default=None, help="this many crops of --data"
    )
    memorise.add_argument(
        "--data", type=Path, default=None, help="folder of crops (folder format or plain images)"
    )
    memorise.add_argument("--model", default="autoencoder", help="registry auto-encoder")
    memorise.add_argument("--steps", type=int, default=600, help="optimiser steps")
    memorise.add_argument("--lr", type=float, default=1e-3, help="AdamW learning rate")
    memorise.add_argument("--every", type=int, default=100, help="measure every this many steps")
    parser.set_defaults(func=run)


def run_memorise(args: argparse.Namespace) -> int:
    """``--memorise``: the reconstruction error of the crops the auto-encoder trains on."""
    import numpy as np
    import torch

    from core.data.folder import FolderDataset
    from core.io.images import write_text
    from core.train.steps import memorise_autoencoder

    if args.data is None or args.memorise < 1:
        raise ValueError("--memorise N needs N >= 1 and --data DIR")
    side = args.sub_crop[0]
    dataset = FolderDataset(args.data, require_mask=False, require_labels=False)
    if len(dataset) < args.memorise:
        raise ValueError(f"{args.data} has {len(dataset)} samples, fewer than --memorise")
    crops = []
    for index in range(args.memorise):
        sample = dataset[index]
        height, width = sample.image.shape[:2]
        if min(height, width) < side:
            raise ValueError(f"{sample.name} is {width}x{height}, under --sub-crop {side}")
        top, left = (height - side) // 2, (width - side) // 2
        crops.append(sample.image[top : top + side, left : left + side])
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    def show(row: dict) -> None:
        print(f"  step {row['step']:6d}  mean |x - x^| {row['l1']:.4f}  ({row['elapsed_s']:.0f} s)")

    print(
        f"{args.model} memorising {len(crops)} crops of {side} px, batch {args.batch_size}, "
        f"lr {args.lr:g}, {torch.get_num_threads()} threads"
    )
    result = memorise_autoencoder(
        np.stack(crops),
        model_name=args.model,
        steps=args.steps,
        lr=args.lr,
        batch_size=args.batch_size,
        precision=args.precision,
        every=args.every,
        seed=args.seed,
        on_measure=show,
    )
    result.update(data=str(args.data), threads=torch.get_num_threads())
    print(f"  ({result['precision']}) the flat mean colour scores {result['flat_l1']:.4f}")
    if args.json is not None:
        write_text(args.json, json.dumps(result, indent=1) + "\n")
        print(f"figures written to {args.json}")
    return 0


def run_train_steps(args: argparse.Namespace) -> int:
    """``--train-step``: one row per sub-crop side, median step time over ``--repeats``."""
    import torch

    from core.io.images import write_text
    from core.train.steps import time_train_steps

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    rows = [
        time_train_steps(
            args.train_step,
            batch_size=args.batch_size,
            side=side,
            precision=args.precision,
            repeats=args.repeats,
            seed=args.seed,
        )
        for side in args.sub_crop
    ]
    figures = {
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "train_steps": rows,
    }
    print(f"training steps, {figures['threads']} torch threads, median of {args.repeats}")
    for row in rows:
        print(
            f"  {row['model']} ({row['step']} step) batch {row['batch_size']} x "
            f"{row['side_px']} px, {row['precision']}:"
            f" {row['step_median_s'] * 1000:8.1f} ms/step, {row['images_per_s']:7.1f} images/s"
        )
    if args.json is not None:
        write_text(args.json, json.dumps(figures, indent=1) + "\n")
        print(f"figures written to {args.json}")
    return 0


def _median_s(step, repeats: int) -> float:
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        step(i)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _synthetic_frame(seed: int, width: int = 1920, height: int = 1080):
    """A textured frame with a perspective track; stands in when no demo frame generator exists."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    image = rng.integers(60, 200, (height, width, 3), dtype=np.uint8)
    image = cv2.GaussianBlur(image, (0, 0), 2.0)
    mask = np.zeros((height, width), np.uint8)
    # ~1.5 m gauge seen by the default camera (fx 1900 px, 2.6 m up): ~380 px wide at the bottom
    near_half, far_half, horizon = 190, 3, int(0.45 * height)
    centre = width // 2
    polygon = np.array(
        [
            [centre - near_half, height - 1],
            [centre + near_half, height - 1],
            [centre + far_half, horizon],
            [centre - far_half, horizon],
        ],
        np.int32,
    )
    cv2.fillPoly(mask, [polygon], 1)
    return image, mask, "synthetic trapezoid track (core.data.synth.make_demo_frame unavailable)"


def _proposal_median_s(frame, proposer: str, repeats: int) -> tuple[float, int]:
    """(median seconds of a warm proposal of `frame` as `detect` makes it, long side it ran at)."""
    from core.detect.pipeline import propose_rail_mask
    from core.detect.railmask import load_proposer

    model = load_proposer(str(proposer))  # load outside the timing, as the app keeps it cached
    propose_rail_mask(frame, proposer)  # warm-up
    seconds = _median_s(lambda _: propose_rail_mask(frame, proposer), repeats)
    return seconds, model.proposal_size


def _current_rss_mb() -> float | None:
    """Resident set size now (Linux /proc), for the baseline under a peak; None elsewhere."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _demo_frame(seed: int):
    try:
        from core.data.synth import make_demo_frame

        frame = make_demo_frame(seed, width=1920, height=1080, with_obstacle=True)
    except ImportError:  # the world renderer is optional for timing
        return _synthetic_frame(seed)
    return frame.image, frame.rail_mask, f"core.data.synth.make_demo_frame({seed})"


def run(args: argparse.Namespace) -> int:
    import resource
    import tracemalloc

    import numpy as np
    import torch

    from core import viz
    from core.cli.score import detector_from_args
    from core.detect.pipeline import localise_score
    from core.io.images import write_text

    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.train_step:
        return run_train_steps(args)
    if args.memorise is not None:
        return run_memorise(args)
    rng = np.random.default_rng(args.seed)
    crop = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
    crop_mask = np.zeros((224, 224), np.uint8)
    crop_mask[:, 56:168] = 1

    start = time.perf_counter()
    detector = detector_from_args(args)
    load_s = time.perf_counter() - start
    start = time.perf_counter()
    crop_score = detector.score(crop, crop_mask)
    k, theta = detector.default_kernel, detector.default_threshold
    localise_score(crop_score, k, theta)
    first_s = time.perf_counter() - start

    def crop_detect(_: int) -> None:
        score = detector.score(crop, crop_mask)
        localise_score(score, k, theta)

    crop_detect_s = _median_s(crop_detect, args.repeats)

    def retune(score, image):
        def step(i: int) -> None:
            kernel, threshold = SETTINGS[i % len(SETTINGS)]
            viz.detection_overlay(image, localise_score(score, kernel, threshold))

        return step

    crop_retune_s = _median_s(retune(crop_score, crop), args.repeats)

    frame, frame_mask, frame_source = _demo_frame(args.seed)
    rss_before_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rss_now_mb = _current_rss_mb()
    tracemalloc.start()
    start = time.perf_counter()
    frame_score = detector.score(frame, frame_mask)
    frame_score_s = time.perf_counter() - start
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # Scores of an untrained net hover near 0.5, so θ = 0.3 floods the frame: the worst case.
    frame_retune_s = _median_s(retune(frame_score, frame), args.repeats)
    propose_s, propose_size = _proposal_median_s(frame, args.proposer, args.repeats)

    figures = {
        "weights": detector.name,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "repeats": args.repeats,
        "load_s": load_s,
        "crop_first_detect_s": first_s,
        "crop_cold_detect_s": load_s + first_s,
        "crop_detect_median_s": crop_detect_s,
        "crop_retune_median_s": crop_retune_s,
        "frame_size": [int(frame.shape[1]), int(frame.shape[0])],
        "frame_source": frame_source,
        "frame_crops": len(frame_score.crops),
        "frame_rail_coverage": float(
            (frame_score.coverage & (frame_mask != 0)).sum() / max(1, int(frame_mask.sum()))
        ),
        "frame_score_s": frame_score_s,
        "frame_retune_median_s": frame_retune_s,
        "proposer": str(args.proposer),
        "proposer_long_side_px": propose_size,
        "frame_propose_median_s": propose_s,
        "rss_peak_before_frame_mb": rss_before_mb,
        "rss_before_frame_mb": rss_now_mb,
        "rss_peak_mb": rss_peak_mb,
        "frame_traced_peak_mb": traced_peak / 2**20,
    }
    rows = [
        ("weights load", figures["load_s"], "s"),
        ("224 crop: first detect (loaded)", first_s, "s"),
        ("224 crop: cold detect (load + first)", load_s + first_s, "s"),
        ("224 crop: detect, median", crop_detect_s, "s"),
        ("224 crop: K_d/θ change, median", crop_retune_s * 1000, "ms"),
        (f"1920x1080: score ({len(frame_score.crops)} crops)", frame_score_s, "s"),
        ("1920x1080: K_d/θ change, median", frame_retune_s * 1000, "ms"),
        (f"1920x1080: rail mask at {propose_size} px, median", propose_s, "s"),
        ("RSS before scoring the frame", rss_now_mb or float("nan"), "MB"),
        ("peak RSS (process, after the frame)", rss_peak_mb, "MB"),
        ("1920x1080: traced numpy peak", figures["frame_traced_peak_mb"], "MB"),
    ]
    print(f"weights {detector.name}, {figures['threads']} torch threads, frame: {frame_source}")
    for label, value, unit in rows:
        print(f"  {label:<42} {value:9.3f} {unit}")
    if args.json is not None:
        write_text(args.json, json.dumps(figures, indent=1) + "\n")
        print(f"figures written to {args.json}")
    return 0
