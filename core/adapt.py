"""Adapt a local detector to one railway line from that line's own obstacle-free frames.

The paper's method needs nothing but obstacle-free images with rail masks, and a railway that
records its own cab footage has thousands. `adapt` turns a folder of such frames into weights
that know the line:

1. read the frames and their rail masks (given, corrected on the Label page, reprojected, or
   proposed by the rail-mask proposer), and hold a part of the frames out;
2. cut ROI crops along the track the seed's way (§1.3, from the mask) and paste synthetic
   obstacles onto them (procedural cut-outs and any the user supplies) as "not railway":
   `core.data.synth.write_fishy_frames`, for the adaptation frames and, separately, the held-out
   ones;
3. fine-tune the base weights (``train.init_weights``) on those crops, mixed with a small part of
   the embedded world (so the network keeps what it knew), through the one training loop
   (`core.train.run.train_recipe`) and a recipe written beside the weights, which reruns with
   ``python -m core train``;
4. score base and adapted weights on the held-out frames' crops, pick (K, θ) there, and write the
   before/after table into the card.

The line's crops are the bulk of what the network sees: a handful of real crops beside thousands
of world crops moved nothing (issue figures), so the world part is kept small.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.evaluate import LINE_HOLDOUT_SET, bounded_record, grid_at, pick_setting
from core.io.weights import DEFAULT_DETECTOR

Progress = Callable[[dict[str, Any]], None]

# The world part of the mixture: a few hundred crops keep the world's look in view without
# outnumbering the line's crops (30 frames of a line give ~600 obstacle crops at 6 variants).
WORLD_MIX = {
    "crops": 200,
    "crops_per_scene": 2,
    "negatives": 400,
    "objects": 600,
    "objects_per_frame": 2,
}
# `core adapt --railmask` fine-tunes the proposer only with at least this many given masks.
MIN_RAILMASK_FRAMES = 20
# L2-SP strength toward the base weights: on the stand-in line it halved the in-distribution F1
# loss of plain fine-tuning at the same gain on the line (docs/BENCHMARKS.md, fourteenth session).
ANCHOR = 0.01
# The second member the Train page offers for an ensemble (`AdaptSettings.ensemble`): the widest
# receptive field, whose errors differ most from local_rf21's (docs/BENCHMARKS.md, seventeenth
# session).
ENSEMBLE_PARTNER = "local_rf51"
# Where the Train page's ensemble pastes obstacle feet (`AdaptSettings.far_bias`): the pair was
# measured on the stand-in line with far-away pastes (docs/BENCHMARKS.md, seventeenth and
# thirtieth sessions); one net alone loses in distribution with them (sixteenth session).
ENSEMBLE_FAR_BIAS = 2.0


@dataclass(frozen=True, slots=True)
class LineFrame:
    """One obstacle-free frame of the user's line.

    Attributes:
        name: the image's stem (``NAME`` of ``NAME.png``).
        image: (H, W, 3) uint8 RGB.
        rail_mask: (H, W) uint8 {0, 1}, the rail mask E (rail heads and the area between them).
        mask_source: "given" (``NAME_mask.png``) or "proposed" (the rail-mask proposer).
    """

    name: str
    image: np.ndarray
    rail_mask: np.ndarray
    mask_source: str


@dataclass(frozen=True, slots=True)
class AdaptSettings:
    """Everything `adapt` needs besides the frames (the CLI's and the Train page's inputs).

    Attributes:
        out: the ``.safetensors`` to write; the card (``.json``) and recipe (``.toml``) go beside.
        base: weights fine-tuned from (a shipped name or a path); also the "before" row.
        holdout: fraction of the frames held out for (K, θ) and the before/after table.
        min_holdout: at least this many frames are held out.
        steps: optimiser steps of the fine-tuning.
        lr: peak learning rate (a tenth to a fifth of training from scratch).
        anchor: L2-SP strength α toward the base weights (``train.anchor``): keeps what the base
            knew of the rest of the world while it learns the line (0: plain fine-tuning).
        variants: obstacle pastes per crop box of an adaptation frame.
        holdout_variants: the same for held-out frames.
        crop_scale: (low, high) zoom of the seed's crop side per paste (as `core data fishy`).
        far_bias: foot points of the pastes drawn in proportion to d^-far_bias (d: rail
            distance there; `core.data.synth.write_fishy_frames`); 0 = every image row alike.
        obstacles: optional folder of RGBA cut-outs (PNG with alpha) pasted beside the
            procedural ones ("" for none).
        bank_size: procedural cut-outs drawn for the line's crops (each costs ~0.1 s to draw).
        world: mix in the small embedded-world part (`WORLD_MIX`); off trains on the line only.
        seed: the one seed (split, pasting, training).
        threads: torch threads.
        work_dir: where the crops, the run folder and the held-out set go (default: a folder
            beside `out` named ``OUT_STEM.adapt``).
        railmask: also fine-tune the rail-mask proposer on the adaptation frames' given masks
            (needs `MIN_RAILMASK_FRAMES`); written as ``OUT_STEM_railmask.safetensors`` and named
            on the local card as its ``proposer`` when it beats the shipped one on the held-out
            frames.
        railmask_steps: its fine-tuning steps.
        ensemble: further local weights adapted the same way on the same crops (each its own
            member recipe); the result averages them all with `base`
            (`core.models.ensemble.MeanEnsemble`, ``kind = "ensemble"`` recipe). The "before"
            row is then the same average of the unadapted weights.
    """

    out: Path
    base: str = DEFAULT_DETECTOR
    holdout: float = 0.25
    min_holdout: int = 3
    steps: int = 800
    lr: float = 0.03
    anchor: float = ANCHOR
    variants: int = 6
    holdout_variants: int = 2
    crop_scale: tuple[float, float] = (0.7, 2.4)
    far_bias: float = 0.0
    obstacles: str = ""
    bank_size: int = 200
    world: bool = True
    seed: int = 0
    threads: int = 2
    work_dir: Path | None = None
    railmask: bool = False
    railmask_steps: int = 300
    ensemble: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "ensemble", tuple(str(name) for name in self.ensemble))
        if self.base in self.ensemble or len(set(self.ensemble)) != len(self.ensemble):
            raise ValueError(f"each ensemble member must be named once: {self.bases}")
        if Path(self.out).suffix != ".safetensors":
            raise ValueError(f"--out must be a .safetensors path, got {self.out}")
        if not 0.0 < self.holdout < 1.0:
            raise ValueError(f"holdout must be a fraction in (0, 1), got {self.holdout}")
        if min(self.steps, self.variants, self.holdout_variants, self.bank_size) < 1:
            raise ValueError("steps, variants, holdout_variants and bank_size must be >= 1")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if not self.anchor >= 0:
            raise ValueError(f"anchor must be >= 0, got {self.anchor}")
        if not 0.0 <= self.far_bias <= 4.0:
            raise ValueError(f"far_bias must be in [0, 4], got {self.far_bias}")

    @property
    def bases(self) -> tuple[str, ...]:
        """Every base weights adapted: `base` first, then the `ensemble` members."""
        return (self.base, *self.ensemble)

    @property
    def folder(self) -> Path:
        return Path(self.work_dir or Path(self.out).with_suffix(".adapt"))


@dataclass(frozen=True)
class AdaptResult:
    """What `adapt` wrote and measured.

    Attributes:
        weights: the adapted ``.safetensors``; card and recipe beside it.
        card: the card written.
        before: held-out metrics of the base weights (`holdout_metrics`).
        after: the same for the adapted weights.
        frames: adaptation and held-out frame names.
    """

    weights: Path
    card: dict[str, Any]
    before: dict[str, Any]
    after: dict[str, Any]
    frames: dict[str, list[str]] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Frames


def read_line_frames(
    frames_dir: str | os.PathLike,
    masks_dir: str | os.PathLike | None = None,
    *,
    propose: bool = False,
    proposer: str = "railmask",
    progress: Progress | None = None,
) -> list[LineFrame]:
    """The frames of a folder with their rail masks.

    A frame ``NAME.png`` (any image `core.io.images.list_images` reads) takes ``NAME_mask.png``
    (0/1 or 0/255) from `masks_dir` (default: the frames' folder). Without one, `propose` asks
    the rail-mask proposer; otherwise it is an error naming the frames that lack a mask.

    Raises:
        FileNotFoundError: no frames, or frames without a mask and `propose` off.
        ImageError: an unreadable image or a mask of the wrong size (named).
    """
    from core.io.images import list_images, read_image, read_mask_file

    folder = Path(frames_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder of frames")
    masks = Path(masks_dir) if masks_dir is not None else folder
    if not masks.is_dir():
        raise FileNotFoundError(f"{masks}: no such folder of masks")
    paths = list_images(folder, exclude_suffixes=("_mask.png", "_obstacle.png"))
    if not paths:
        raise FileNotFoundError(f"{folder}: no images (NAME.png, .jpg, ...) found")
    missing = [p.stem for p in paths if not (masks / f"{p.stem}_mask.png").is_file()]
    if missing and not propose:
        raise FileNotFoundError(missing_masks_message(missing, len(paths), masks))
    frames = []
    for i, path in enumerate(paths):
        image = read_image(path)
        mask_path = masks / f"{path.stem}_mask.png"
        if mask_path.is_file():
            mask = read_mask_file(mask_path, image.shape[:2])
            source = "given"
        else:
            from core.detect.railmask import propose_rail_mask

            mask = propose_rail_mask(image, weights=proposer)
            source = "proposed"
        frames.append(LineFrame(path.stem, image, (mask > 0).astype(np.uint8), source))
        if progress:
            progress({"phase": "frames", "done": i + 1, "total": len(paths)})
    return frames


def missing_masks_message(missing: list[str], total: int, masks: Path) -> str:
    """What to say when `missing` frames (of `total`) have no ``NAME_mask.png`` in `masks`."""
    shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
    return (
        f"{len(missing)} of {total} frames have no NAME_mask.png in {masks} ({shown}); "
        "give the masks, or ask for proposed ones (--propose)"
    )


def decode_uploads(uploads: list[tuple[str, bytes]]) -> list[np.ndarray]:
    """Decode uploaded photos, in order; the first one that fails is named in the error.

    Raises:
        ImageError: a photo that cannot be decoded (named).
    """
    from core.io.images import ImageError, read_image

    decoded = []
    for file_name, data in uploads:
        try:
            decoded.append(read_image(data))
        except ImageError as err:
            raise ImageError(f"{file_name}: {err}") from err
    return decoded


def count_line_frames(frames_dir: str | os.PathLike) -> tuple[int, int]:
    """(frames, frames with a NAME_mask.png beside them) in a folder, without decoding any."""
    from core.io.images import list_images

    paths = list_images(frames_dir, exclude_suffixes=("_mask.png", "_obstacle.png"))
    return len(paths), sum(p.with_name(f"{p.stem}_mask.png").is_file() for p in paths)


def write_uploaded_frames(
    uploads: list[tuple[str, bytes]], folder: Path, *, min_frames: int = 5, max_frames: int = 20
) -> list[str]:
    """Decode uploaded photos and write them as ``NAME.png`` frames for `adapt` (no masks).

    Names are the uploads' stems made safe for files (letters, digits, ``-``, ``_``), numbered
    when two collide. Every upload is decoded first, so a bad one writes nothing.

    Args:
        uploads: (file name, bytes) pairs.
        folder: where the frames go (created).
        min_frames: fewer photos than this are refused (too few to hold some out).
        max_frames: more than this are refused (the app's quick adaptation is for a handful).

    Returns:
        The names written.

    Raises:
        ValueError: too few or too many photos.
        ImageError: a photo that cannot be decoded (named).
    """
    import re

    from core.io.images import write_png

    if not min_frames <= len(uploads) <= max_frames:
        raise ValueError(f"give {min_frames} to {max_frames} photos, got {len(uploads)}")
    decoded, names = decode_uploads(uploads), []
    for file_name, _ in uploads:
        stem = re.sub(r"[^A-Za-z0-9_-]+", "_", Path(file_name).stem).strip("_") or "photo"
        name, n = stem, 1
        while name in names:
            n += 1
            name = f"{stem}_{n}"
        names.append(name)
    for name, image in zip(names, decoded, strict=True):
        write_png(Path(folder) / f"{name}.png", image)
    return names


def split_frames(
    frames: list[LineFrame], holdout: float, min_holdout: int, seed: int
) -> tuple[list[LineFrame], list[LineFrame]]:
    """A seeded split into adaptation and held-out frames, by name (not by position).

    Raises:
        ValueError: fewer than ``min_holdout + 2`` frames (too few to adapt and to check).
    """
    if len(frames) < min_holdout + 2:
        raise ValueError(
            f"{len(frames)} frames: adapting needs at least {min_holdout + 2} "
            f"({min_holdout} held out to pick (K, θ) and check, the rest to train on)"
        )
    n_holdout = max(min_holdout, round(holdout * len(frames)))
    order = sorted(frames, key=lambda f: f.name)
    picks = np.random.default_rng(seed).permutation(len(order))
    held = set(int(i) for i in picks[:n_holdout])
    adapt_frames = [f for i, f in enumerate(order) if i not in held]
    holdout_frames = [f for i, f in enumerate(order) if i in held]
    return adapt_frames, holdout_frames


def obstacle_bank(seed: int, size: int, obstacles: str = ""):
    """`size` procedural cut-outs plus the user's RGBA cut-outs (a folder of PNGs), if any."""
    from core.world.obstacles import ObstacleBank

    bank = ObstacleBank.procedural(seed, size)
    if obstacles:
        bank = bank + ObstacleBank.from_rgba_folder(obstacles)
    return bank


def write_line_set(
    frames: list[LineFrame],
    out_dir: Path,
    *,
    bank,
    seed: int,
    variants: int,
    crop_scale: tuple[float, float],
    far_bias: float = 0.0,
) -> dict[str, Any]:
    """FishyRails crops of `frames` in `out_dir` (see `core.data.synth.write_fishy_frames`).

    Returns:
        The set's stats (``positives``: obstacle crops written, each with its clean twin).

    Raises:
        ValueError: no crop could be cut (the masks show no track the crop rule can follow).
    """
    from core.data.synth import write_fishy_frames

    stats = write_fishy_frames(
        [(f.name, f.image, f.rail_mask) for f in frames],
        out_dir,
        bank=bank,
        seed=seed,
        variants=variants,
        crop_scale=crop_scale,
        far_bias=far_bias,
    )
    if stats.positives == 0:
        raise ValueError(
            f"no crop with a pasted obstacle from {len(frames)} frames: do the rail masks show "
            "the track ahead (the main track's rails from the bottom of the frame)?"
        )
    return stats.to_json()


# ---------------------------------------------------------------------------------------------
# Recipe


def adapt_recipe(
    base_card: dict[str, Any],
    settings: AdaptSettings,
    line_folder: Path,
    *,
    base: str | None = None,
    name: str | None = None,
) -> dict[str, Any]:
    """The fine-tuning recipe: the base weights' own recipe, retargeted to the line.

    Keeps the base's model, sampling and augmentation (so the colour-constancy and softness
    augmentation apply to the line's crops too), starts from the base weights, trains on the
    line's crops (``data.objects_folder``) with the small `WORLD_MIX`, for `settings.steps` at
    `settings.lr`; the world validation is skipped (the held-out frames replace it).

    Args:
        base_card: the card of the weights fine-tuned from.
        settings: the adaptation's settings.
        line_folder: the line's FishyRails crops (``data.objects_folder``).
        base: the weights `base_card` belongs to (default `settings.base`).
        name: the recipe's name (default the stem of `settings.out`).

    Raises:
        ValueError: the base card has no resolved PatchClass recipe (not a local detector).
    """
    config = json.loads(json.dumps(base_card.get("resolved_config") or {}))
    if config.get("recipe", {}).get("kind") != "patchclass":
        raise ValueError(
            f"{base_card.get('name', 'the base weights')}: not a local detector with a recipe; "
            "adapt needs PatchClass weights (local_rf13 ... local_rf51)"
        )
    base = base or settings.base
    name = name or Path(settings.out).stem
    config["recipe"].update(
        name=name,
        seed=settings.seed,
        description=f"{base_card.get('name', base)} adapted to a line by core adapt ({name})",
    )
    data = config["data"]
    data["objects_folder"] = str(line_folder.resolve())
    data["positives_folder"] = ""
    if settings.world:
        data.update(WORLD_MIX)
    else:
        # The loop needs a world pool to draw from; a token one keeps the line the whole signal.
        data.update(crops=20, crops_per_scene=2, negatives=60, objects=0, object_twins=False)
    train = config["train"]
    train.update(
        init_weights=str(_base_path(base)),
        steps=settings.steps,
        lr=settings.lr,
        anchor=settings.anchor,
        schedule="onecycle",
        warmup=0.05,
        checkpoint_every=max(50, settings.steps // 5),
        threads=settings.threads,
        log_every=10,
    )
    config["eval"] = line_eval()
    return config


def line_eval() -> dict[str, Any]:
    """An adapted recipe's ``[eval]``: the default grid, and the bounded pick.

    The line's held-out frames choose the default (`holdout_metrics`), over the grid every
    adaptation so far was measured with, whatever the base's own validation used.
    """
    from core.config import LocalEvalConfig, to_dict

    return {**to_dict(LocalEvalConfig()), "pick": "bounded"}


def ensemble_recipe(
    base_cards: list[dict[str, Any]], settings: AdaptSettings, line_folder: Path
) -> dict[str, Any]:
    """An ``kind = "ensemble"`` recipe over one `adapt_recipe` per base, each written beside it.

    The member recipes go to ``OUT_STEM.mI.toml`` (absolute paths in the ensemble recipe, like
    ``data.objects_folder``); every member trains on the same line crops with the same settings.

    Returns:
        The ensemble recipe as a dict (`core.config.to_toml` writes it).
    """
    from core.config import to_toml
    from core.io.images import write_text

    out = Path(settings.out)
    configs = [  # every base checked before a member recipe is written
        adapt_recipe(card, settings, line_folder, base=base, name=f"{out.stem}.m{i}")
        for i, (base, card) in enumerate(zip(settings.bases, base_cards, strict=True))
    ]
    members = []
    for i, (config, card) in enumerate(zip(configs, base_cards, strict=True)):
        path = out.with_name(f"{config['recipe']['name']}.toml")
        header = (
            f"Written by core adapt: member {i + 1} of {len(base_cards)} of {out.stem}.toml, "
            f"{card.get('name', settings.bases[i])} fine-tuned on the line's crops."
        )
        write_text(path, to_toml(config, header))
        members.append(str(path.resolve()))
    names = bases_name(base_cards, settings.bases)
    return {
        "recipe": {
            "name": out.stem,
            "kind": "ensemble",
            "seed": settings.seed,
            "description": f"{names} adapted to a line by core adapt and averaged ({out.stem})",
        },
        "ensemble": {"members": members, "threads": settings.threads},
        "eval": line_eval(),
    }


def ensemble_bases(weights: str) -> tuple[str, ...]:
    """The local weights `adapt` fine-tunes for `weights`: itself, or an ensemble's members.

    An ensemble card (``local_rf21_rf51``, an adapted pair) lists its members' weights files;
    paths relative to the repository (the shipped pair's) are resolved against it.

    Raises:
        FileNotFoundError: no such weights, or a member's weights file is gone (named).
        ValueError: an ensemble card that does not list its members' weights.
    """
    from core.io.weights import load_card
    from core.train.run import REPO_ROOT  # card paths are relative to it (`recipe_reference`)

    card = load_card(weights)
    if card.get("model") != "ensemble":
        return (weights,)
    members = [m.get("weights") for m in card.get("members") or []]
    if len(members) < 2 or not all(members):
        raise ValueError(f"{weights}: an ensemble card without its members' weights files")
    paths = []
    for member in members:
        path = Path(member)
        path = path if path.is_absolute() else REPO_ROOT / path
        if not path.is_file():
            raise FileNotFoundError(f"{weights}: its member {path} is gone; name the bases")
        paths.append(str(path))
    return tuple(paths)


def bases_name(base_cards: list[dict[str, Any]], bases: tuple[str, ...]) -> str:
    """The bases by their cards' names, "local_rf21 + local_rf51" (as given without a name)."""
    return " + ".join(card.get("name", base) for card, base in zip(base_cards, bases, strict=True))


def check_distinct_bases(bases: tuple[str, ...]) -> None:
    """Refuse the same weights named twice, also once by name and once by path.

    Raises:
        ValueError: two bases that resolve to one weights file (both named).
    """
    seen: dict[Path, str] = {}
    for base in bases:
        path = _base_path(base)
        if path in seen:
            raise ValueError(
                f"{seen[path]} and {base} are the same weights ({path}); name each once"
            )
        seen[path] = base


def base_detector(settings: AdaptSettings, base_cards: list[dict[str, Any]]):
    """The "before" detector: `settings.base`, or the average of every base when an ensemble.

    Args:
        settings: the adaptation's settings.
        base_cards: the cards of `settings.bases`, already read (the first one's ``localise``
            for the average; their names for its name).
    """
    from core.detect.pipeline import LocalDetector
    from core.io.weights import load_weights
    from core.models.ensemble import ensemble_of

    if not settings.ensemble:
        return LocalDetector.from_weights(settings.base)
    model = ensemble_of([load_weights(base).model for base in settings.bases]).eval()
    card = {"model": "ensemble", "localise": base_cards[0].get("localise") or {}}
    return LocalDetector(model, card, name=bases_name(base_cards, settings.bases))


def _base_path(base: str) -> Path:
    from core.io.weights import resolve_weights

    return resolve_weights(base).resolve()


def adapt_railmask(
    adapt_frames: list[LineFrame],
    holdout_frames: list[LineFrame],
    settings: AdaptSettings,
    *,
    progress: Progress,
) -> dict[str, Any]:
    """Fine-tune the shipped rail-mask proposer on the frames' given masks (not proposed ones).

    The proposer's own recipe with the line's frames (``data.frames_folder``) beside 60 world
    frames, from the shipped weights, `settings.railmask_steps` steps; its IoU on the held-out
    frames with given masks, at their own size and the proposer's inference size, is the
    before/after.

    Returns:
        ``{"weights", "frames", "before", "after"}`` (IoU dicts of
        `core.train.run.railmask_iou`), or ``{"skipped": why}`` with too few given masks.
    """
    from core.config import parse_recipe, to_toml
    from core.io.images import write_png, write_text
    from core.io.weights import load_card, load_weights, resolve_weights
    from core.train.run import TrainOptions, railmask_iou, train_recipe

    given = [f for f in adapt_frames if f.mask_source == "given"]
    held = [f for f in holdout_frames if f.mask_source == "given"]
    if len(given) < MIN_RAILMASK_FRAMES or not held:
        why = (
            f"{len(given)} adaptation frames with a given mask and {len(held)} held out; "
            f"fine-tuning the proposer needs {MIN_RAILMASK_FRAMES} and at least one"
        )
        progress({"phase": "railmask", "message": f"proposer not fine-tuned: {why}"})
        return {"skipped": why}
    base_card = load_card("railmask")
    config = json.loads(json.dumps(base_card["resolved_config"]))
    out = Path(settings.out)
    name = f"{out.stem}_railmask"
    folder = settings.folder / "railmask_frames"
    for frame in given:
        write_png(folder / f"{frame.name}.png", frame.image)
        write_png(folder / f"{frame.name}_mask.png", frame.rail_mask)
    config["recipe"].update(
        name=name, seed=settings.seed, description=f"railmask adapted to a line ({name})"
    )
    config["data"].update(frames=60, frames_folder=str(folder.resolve()))
    config["train"].update(
        init_weights=str(resolve_weights("railmask").resolve()),
        steps=settings.railmask_steps,
        lr=0.001,
        warmup=0.05,
        checkpoint_every=max(50, settings.railmask_steps // 3),
        threads=settings.threads,
        log_every=10,
    )
    recipe = parse_recipe(config)
    # The held-out frames at their own size, run at the size `detect` proposes at, so before and
    # after are what a user of the line would get.
    images, masks = [f.image for f in held], [f.rail_mask for f in held]
    base = load_weights("railmask").model
    before = railmask_iou(base, images, masks, long_side=base.proposal_size)
    progress({"phase": "railmask", "message": f"fine-tuning the proposer on {len(given)} frames"})
    summary: dict[str, Any] = {
        "frames": len(given),
        "holdout": len(held),
        "long_side_px": base.proposal_size,
        "before": before,
    }

    def validate(model) -> tuple[dict[str, Any], None]:
        summary["after"] = railmask_iou(model, images, masks, long_side=model.proposal_size)
        return {"line_holdout": summary["after"]}, None

    path = out.with_name(f"{name}.safetensors")
    write_text(path.with_suffix(".toml"), to_toml(config, f"Written by core adapt for {out.name}"))
    train_recipe(
        recipe,
        path,
        run_dir=settings.folder / "railmask_run",
        sink=progress,
        options=TrainOptions(resume=False, progress_bar=False),
        recipe_reference=str(path.with_suffix(".toml")),
        validation=validate,
        extra_card={"adapt": summary},
    )
    return {"weights": str(path), **summary}


# ---------------------------------------------------------------------------------------------
# Evaluation on the held-out frames


def holdout_metrics(
    detector, holdout_dir: Path, recipe_eval, default: tuple[int, float]
) -> dict[str, Any]:
    """Evaluate on the held-out crops over the recipe's (K, θ) grid (`core.evaluate` report).

    Args:
        detector: a `LocalDetector`.
        holdout_dir: the held-out frames' FishyRails crops.
        recipe_eval: the recipe's ``[eval]`` (kernels, thresholds).
        default: (K_d, θ) for ``f1_default`` and ``clean_flagged`` (the base card's, for both
            rows, so before and after are compared at one setting).

    Returns:
        `core.evaluate.CARD_METRIC_KEYS` plus ``k_pick``, ``theta_pick``, ``f1_pick`` and
        ``clean_flagged_pick`` (`pick_setting`; the last None without clean crops),
        ``f1_default``, ``clean_flagged`` (fraction of clean crops with a detection at
        `default`) and ``default``.
    """
    from core.evaluate import CARD_METRIC_KEYS, clean_flagged, evaluate_folder

    report = evaluate_folder(
        detector,
        holdout_dir,
        kernels=recipe_eval.kernels,
        thresholds=recipe_eval.thresholds,
        default=default,
    )
    kernel, theta = pick_setting(report)
    at_pick = grid_at(report, kernel, theta)
    return {
        **{k: report.get(k) for k in CARD_METRIC_KEYS},
        "k_pick": kernel,
        "theta_pick": theta,
        "f1_pick": at_pick["f1"],
        "clean_flagged_pick": at_pick["clean_flagged"],
        "f1_default": report["f1_default"],
        "clean_flagged": clean_flagged(report),
        "default": [int(default[0]), float(default[1])],
    }


# ---------------------------------------------------------------------------------------------
# The whole adaptation


def adapt(
    frames: list[LineFrame], settings: AdaptSettings, *, progress: Progress | None = None
) -> AdaptResult:
    """Fine-tune `settings.base` on `frames` (see the module docstring); write weights + card.

    Args:
        frames: the line's obstacle-free frames with rail masks (`read_line_frames`).
        settings: where to write and how to train.
        progress: called with event dicts: ``{"phase", "message"}`` for phases, and the
            training loop's ``{"step", "total", "loss", "elapsed_s", ...}`` lines.

    Returns:
        AdaptResult with the before/after table on the held-out frames.

    Raises:
        ValueError: too few frames, masks that give no crop, base weights that are not local.
    """
    import torch

    from core.config import parse_recipe, to_toml
    from core.detect.pipeline import LocalDetector
    from core.io.images import write_text
    from core.io.weights import load_card
    from core.train.run import TrainOptions, train_recipe

    torch.set_num_threads(settings.threads)
    began = time.perf_counter()
    say = progress or (lambda event: None)
    out = Path(settings.out)
    work = settings.folder
    adapt_frames, holdout_frames = split_frames(
        frames, settings.holdout, settings.min_holdout, settings.seed
    )
    check_distinct_bases(settings.bases)
    base_cards = [load_card(base) for base in settings.bases]
    base_card = base_cards[0]
    line_dir, holdout_dir = work / "line_crops", work / "holdout_crops"
    # The recipe first: weights that are not local are refused before any pasting.
    if settings.ensemble:
        config = ensemble_recipe(base_cards, settings, line_dir)
    else:
        config = adapt_recipe(base_card, settings, line_dir)
    recipe = parse_recipe(config)
    bank = obstacle_bank(settings.seed, settings.bank_size, settings.obstacles)
    say({"phase": "data", "message": f"pasting obstacles on {len(adapt_frames)} frames' crops"})
    for folder in (line_dir, holdout_dir):
        _clear_set(folder)
    line_stats = write_line_set(
        adapt_frames,
        line_dir,
        bank=bank,
        seed=settings.seed,
        variants=settings.variants,
        crop_scale=settings.crop_scale,
        far_bias=settings.far_bias,
    )
    holdout_stats = write_line_set(
        holdout_frames,
        holdout_dir,
        bank=bank,
        seed=settings.seed + 1,
        variants=settings.holdout_variants,
        crop_scale=settings.crop_scale,
        far_bias=settings.far_bias,
    )
    localise = base_card.get("localise") or {}
    default = (int(localise.get("density_kernel", 11)), float(localise.get("threshold", 0.9)))
    before_detector = base_detector(settings, base_cards)
    say({"phase": "eval", "message": f"scoring {before_detector.name} on the held-out frames"})
    before = holdout_metrics(before_detector, holdout_dir, recipe.eval, default)
    summary: dict[str, Any] = {
        "base": bases_name(base_cards, settings.bases),
        "frames": {
            "adapt": [f.name for f in adapt_frames],
            "holdout": [f.name for f in holdout_frames],
        },
        "mask_sources": sorted({f.mask_source for f in frames}),
        # How the line's crops were made: the recipe beside the weights covers the training only.
        "pasting": {
            "variants": settings.variants,
            "holdout_variants": settings.holdout_variants,
            "crop_scale": list(settings.crop_scale),
            "far_bias": settings.far_bias,
            "bank_size": settings.bank_size,
            "obstacles": settings.obstacles,
            "holdout": settings.holdout,
            "seed": settings.seed,
        },
        "line_crops": line_stats["positives"],
        "holdout_crops": holdout_stats["positives"],
        "before": before,
        "work_dir": str(work),
    }

    extra: dict[str, Any] = {"adapt": summary}
    if settings.railmask:
        proposer = adapt_railmask(adapt_frames, holdout_frames, settings, progress=say)
        summary["railmask"] = proposer
        # The adapted proposer proposes this detector's masks only where it beats the shipped one.
        if "after" in proposer and proposer["after"]["iou"] > proposer["before"]["iou"]:
            extra["proposer"] = proposer["weights"]

    def validate(model) -> tuple[dict[str, Any], dict[str, Any]]:
        say({"phase": "eval", "message": "scoring the adapted weights on the held-out frames"})
        detector = LocalDetector(model.eval(), {"model": getattr(model, "model_name", "")})
        summary["after"] = holdout_metrics(detector, holdout_dir, recipe.eval, default)
        after = summary["after"]
        # (K, θ) chosen on the held-out frames of the line (`pick_setting`).
        localise = {
            "density_kernel": after["k_pick"],
            "threshold": after["theta_pick"],
            "pick": bounded_record(
                LINE_HOLDOUT_SET,
                {"f1": after["f1_pick"], "clean_flagged": after["clean_flagged_pick"]},
            ),
        }
        return {"line_holdout": after}, localise

    recipe_path = out.with_suffix(".toml")
    header = (
        f"Written by core adapt: {summary['base']} fine-tuned on {len(adapt_frames)} frames of "
        f"a line.\nReproduce: python -m core train {recipe_path.name} --out {out.name}\n"
        "(data.objects_folder holds the line's crops with pasted obstacles; keep it to rerun.)"
    )
    write_text(recipe_path, to_toml(config, header))
    card = train_recipe(
        recipe,
        out,
        run_dir=work / "run",
        sink=say,
        options=TrainOptions(resume=False, progress_bar=False),
        recipe_reference=str(recipe_path),
        validation=validate,
        extra_card=extra,
    )
    say({"phase": "done", "message": f"adapted in {time.perf_counter() - began:.0f} s"})
    return AdaptResult(out, card, before, summary["after"], summary["frames"])


def _clear_set(folder: Path) -> None:
    """Empty a generated crop folder of an earlier run (only files this module writes)."""
    if not folder.is_dir():
        return
    for path in folder.iterdir():
        if path.is_file() and path.suffix in (".png", ".txt", ".json"):
            path.unlink()


def table(before: dict[str, Any], after: dict[str, Any]) -> list[dict[str, Any]]:
    """The before/after rows on the held-out frames (the CLI's and the Train page's table).

    Args:
        before: `holdout_metrics` of the base weights (as on the card's ``adapt`` entry).
        after: the same for the adapted weights.
    """
    rows = []
    for label, metrics in (("before", before), ("after", after)):
        rows.append(
            {
                "weights": label,
                "auroc": metrics.get("auroc"),
                "f1_best": metrics.get("f1_best"),
                "k_theta": f"({metrics.get('k_best')}, {metrics.get('theta_best')})",
                "picked": f"({metrics.get('k_pick')}, {metrics.get('theta_pick')})",
                "f1_picked": metrics.get("f1_pick"),
                "flagged_picked": metrics.get("clean_flagged_pick"),
                "f1_default": metrics.get("f1_default"),
                "clean_flagged": metrics.get("clean_flagged"),
                "default": metrics.get("default"),
            }
        )
    return rows
