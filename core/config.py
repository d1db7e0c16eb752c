"""TOML files -> frozen dataclasses, strictly: unknown keys and wrong types are errors.

Recipes (``weights_recipes/NAME.toml``) are read with `load_recipe`, which also applies dotted
command-line overrides (``train.lr=0.05``) converted to the field's type. `to_dict` gives the
*resolved* config (every default filled in), which goes into the weights card so a card says
exactly what produced it.

The generic part (`from_dict`, `apply_overrides`, `to_dict`, `load_toml`) works for any tree of
frozen dataclasses; the recipe schemas below are the ones RailSight trains from.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

T = TypeVar("T")

# Sources of `core.world.negatives.default_negatives`, by the names the cache records.
NEGATIVE_KINDS = ("photos", "procedural", "scenes", "folder")


# --------------------------------------------------------------------------------------------
# Generic strict conversion


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: expected a table, got {value!r}")
        return from_dict(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for option in (a for a in args if a is not type(None)):
            try:
                return _coerce(option, value, where)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(errors[0] if len(errors) == 1 else f"{where}: {value!r} fits no option")
    if origin is Literal:
        if value not in args:
            raise ValueError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if tp is dict or origin is dict:
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: unsupported config field type {_type_name(tp)}")


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build the frozen dataclass `cls` from a mapping, recursively and strictly.

    Args:
        cls: a dataclass whose fields are bool/int/float/str, Literal, tuples, dicts, optional
            values or nested dataclasses.
        data: parsed TOML (or JSON) for it; missing keys take the field defaults.
        where: dotted location used in error messages.

    Raises:
        ValueError: an unknown key (the message lists the valid ones), a missing required key,
            or a value of the wrong type.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(
            f"unknown key{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(prefix + k for k in unknown)}; valid keys"
            f"{' in [' + where + ']' if where else ''}: {', '.join(fields)}"
        )
    kwargs = {name: _coerce(hints[name], value, prefix + name) for name, value in data.items()}
    missing = [
        name
        for name, f in fields.items()
        if name not in kwargs
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ValueError(f"missing required key(s) {', '.join(prefix + k for k in missing)}")
    return cls(**kwargs)


def to_dict(config: Any) -> Any:
    """The resolved config as JSON-native data (dicts, lists, numbers, strings, booleans)."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: to_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, Mapping):
        return {str(k): to_dict(v) for k, v in config.items()}
    if isinstance(config, (list, tuple)):
        return [to_dict(v) for v in config]
    return config


def _parse_value(text: str) -> Any:
    # TOML literal syntax for numbers, booleans and arrays; anything unparsable is a bare string.
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(cls: type, data: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` overrides to parsed TOML `data` for the dataclass `cls`.

    The value is read as a TOML literal (``0.05``, ``true``, ``[1, 2]``, ``"text"``) and falls back
    to a plain string; a string-typed field keeps the raw text. Paths are checked against `cls`
    so a typo fails with the valid names. Keys below a free-form table field (a ``dict``) are not
    checked.

    Returns:
        A new nested dict; `data` is not modified.

    Raises:
        ValueError: malformed override or unknown key.
    """
    result = to_dict(dict(data))
    for override in overrides:
        key, sep, raw = override.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"override {override!r} must look like section.key=value")
        parts = key.split(".")
        node_cls: Any = cls
        node = result
        for depth, part in enumerate(parts):
            is_last = depth == len(parts) - 1
            if node_cls is not None:
                hints = typing.get_type_hints(node_cls)
                if part not in hints:
                    where = ".".join(parts[:depth]) or "the top level"
                    raise ValueError(
                        f"override {key!r}: unknown key {part!r} in {where}; valid keys: "
                        f"{', '.join(f.name for f in dataclasses.fields(node_cls))}"
                    )
                field_type = hints[part]
            else:
                field_type = Any
            if is_last:
                value = _parse_value(raw.strip())
                if field_type is str and not isinstance(value, str):
                    value = raw.strip()
                node[part] = value
            else:
                if not isinstance(node.get(part, {}), dict):
                    raise ValueError(f"override {key!r}: {part!r} is not a table")
                node = node.setdefault(part, {})
                node_cls = field_type if dataclasses.is_dataclass(field_type) else None
    return result


def load_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file, turning syntax errors into a ValueError that names the file."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"{path}: no such config file") from err
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: invalid TOML ({err})") from err


# --------------------------------------------------------------------------------------------
# Recipe schemas


@dataclass(frozen=True, slots=True)
class RecipeInfo:
    """``[recipe]``: what this recipe makes.

    Attributes:
        name: weights name; the output is ``weights_recipes/NAME.safetensors`` unless ``--out``.
        kind: which training pipeline runs it.
        seed: the one seed for model initialisation and every training draw.
        description: one line for the card and the app's weights picker.
    """

    name: str
    kind: Literal["patchclass", "railmask", "autoencoder", "patchdiff", "ensemble"]
    seed: int = 0
    description: str = ""


@dataclass(frozen=True, slots=True)
class ModelSection:
    """``[model]``: a registry name plus optional overrides of its config fields."""

    name: str
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """``[train]``: optimisation (seed §4.3 defaults: SGD 0.1, momentum 0.9, wd 1e-4, steps).

    Attributes:
        steps: optimiser steps in total.
        batch_size: samples per step.
        optimizer: "sgd" (with Nesterov off, as the seed) or "adamw".
        lr: peak learning rate.
        momentum: SGD momentum, or AdamW's beta1.
        weight_decay: L2 (SGD) or decoupled (AdamW) weight decay.
        schedule: "multistep" (x gamma at each milestone), "onecycle" (linear warm-up then cosine
            to zero) or "constant".
        milestones: multistep boundaries as fractions of `steps` (seed: epochs 10/20/25 of 30).
        gamma: multistep factor.
        warmup: fraction of `steps` of linear warm-up (onecycle; also allowed for multistep).
        checkpoint_every: steps between checkpoints in the run folder (0: only at the end).
        threads: torch intra-op threads (the target machine has 2 cores).
        log_every: steps between progress lines / callback calls.
        precision: "float32"; "bfloat16" autocast for the forward pass (about twice as fast on
            CPUs with AMX / AVX512-BF16, several times slower on others; the loss and the weights
            stay float32); or "auto": bfloat16 where the CPU has it natively, else float32 (the
            card's ``throughput.precision`` says which ran).
        init_weights: start from these weights (a shipped name or a ``.safetensors`` path of the
            same model) instead of a fresh initialisation: fine-tuning, as `core adapt` does.
        anchor: L2-SP strength α (`core.losses.anchor`): the loss gains α · ½‖θ − θ_init‖², which
            keeps fine-tuned weights near `init_weights` (needs them); 0 is plain fine-tuning.
            PatchClass, PatchDiff and rail-mask recipes.
    """

    steps: int = 1500
    batch_size: int = 32
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: float = 0.1
    momentum: float = 0.9
    weight_decay: float = 1e-4
    schedule: Literal["multistep", "onecycle", "constant"] = "multistep"
    milestones: tuple[float, ...] = (0.5, 0.75, 0.9)
    gamma: float = 0.1
    warmup: float = 0.0
    checkpoint_every: int = 500
    threads: int = 2
    log_every: int = 10
    precision: Literal["float32", "bfloat16", "auto"] = "float32"
    init_weights: str = ""
    anchor: float = 0.0

    def __post_init__(self) -> None:
        if self.anchor < 0:
            raise ValueError(f"train.anchor must be >= 0, got {self.anchor}")
        if self.anchor and not self.init_weights:
            raise ValueError("train.anchor pulls toward train.init_weights: set them too")
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("train.steps and train.batch_size must be >= 1")
        if not all(0.0 < m < 1.0 for m in self.milestones):
            raise ValueError(f"train.milestones are fractions in (0, 1), got {self.milestones}")
        if not 0.0 <= self.warmup < 1.0:
            raise ValueError(f"train.warmup must be in [0, 1), got {self.warmup}")
        if self.lr <= 0:
            raise ValueError(f"train.lr must be > 0, got {self.lr}")


@dataclass(frozen=True, slots=True)
class AugmentConfig:
    """``[augment]``: photometric and geometric jitter, applied alike to positives and negatives.

    Applying the same jitter to both classes matters: otherwise the network could learn to spot
    the augmentation rather than the content. Probabilities are per sample.

    Attributes:
        flip: probability of a horizontal flip.
        colour: max relative change of brightness, contrast and saturation.
        gamma: max |log gamma| of a gamma curve.
        blur: probability of a Gaussian blur with sigma in [0.3, 1.5] px.
        noise: probability of additive Gaussian noise with sigma in [1, 8] grey levels.
        jpeg: probability of a JPEG round trip at quality 30-90.
        blur_max: largest Gaussian blur sigma, px (real video stills are often softer than 1.5).
        white_balance: probability of a random white-balance cast (colour constancy: the network
            must not learn the world's palette). Gains exp(±t) on R / B (colour temperature),
            exp(g) on G (tint), plus a little per-channel jitter, at constant luminance.
        white_balance_strength: max |log gain| of the temperature and tint terms.
        hue: probability of a hue rotation (a rotation of the chroma plane in YIQ; luma kept).
        hue_deg: max |angle| of that rotation, degrees.
        greyscale: probability of turning the sample grey (luma in all three channels).
        motion_blur: probability of a linear motion blur of 3 to ``motion_max`` px, any direction.
        motion_max: longest motion-blur kernel, px.
        resample: probability of a 1.5-3x down-and-up resampling (soft, low-resolution footage).
        shadow: probability of 1-3 straight cast-shadow bands across the sample (poles, masts,
            wires, bridges; `core.train.data.random_shadow_bands`): the track in shade is
            still track. Applied first, as the scene's light, before the camera's jitter.
        shadow_depth: darkest shadow gain is ``1 - shadow_depth``.
        random_conv: probability of a random-convolution jitter (RandConv, Xu et al. 2021;
            `core.train.data.random_convolution`): a random 3 -> 3 channel k x k filter mixed
            with the sample by a random weight, so neither the world's palette nor its exact
            textures tell railway from the rest. Applied after the colour-constancy casts.
        random_conv_kernels: the kernel sides k to draw from (odd, 1-9 px; 1 is a colour mixing).

    The options after ``jpeg`` draw nothing from the random stream while they are 0, so recipes
    that leave them out keep their samples byte for byte.
    """

    flip: float = 0.5
    colour: float = 0.25
    gamma: float = 0.25
    blur: float = 0.3
    noise: float = 0.3
    jpeg: float = 0.3
    blur_max: float = 1.5
    white_balance: float = 0.0
    white_balance_strength: float = 0.25
    hue: float = 0.0
    hue_deg: float = 30.0
    greyscale: float = 0.0
    motion_blur: float = 0.0
    motion_max: int = 9
    resample: float = 0.0
    shadow: float = 0.0
    shadow_depth: float = 0.6
    random_conv: float = 0.0
    random_conv_kernels: tuple[int, ...] = (1, 3, 5)

    def __post_init__(self) -> None:
        probabilities = ("flip", "blur", "noise", "jpeg", "white_balance", "hue", "greyscale")
        for name in (*probabilities, "motion_blur", "resample", "shadow", "random_conv"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"augment.{name} is a probability in [0, 1]")
        if self.blur_max < 0.3:
            raise ValueError(f"augment.blur_max must be >= 0.3 px, got {self.blur_max}")
        if not 0.0 <= self.white_balance_strength <= 1.0:
            raise ValueError("augment.white_balance_strength is a |log gain| in [0, 1]")
        if not 0.0 <= self.hue_deg <= 180.0:
            raise ValueError(f"augment.hue_deg must be in [0, 180], got {self.hue_deg}")
        if self.motion_max < 3:
            raise ValueError(f"augment.motion_max must be >= 3 px, got {self.motion_max}")
        if not 0.15 < self.shadow_depth < 1.0:
            raise ValueError(f"augment.shadow_depth must be in (0.15, 1), got {self.shadow_depth}")
        kernels = self.random_conv_kernels
        if not kernels or any(k % 2 == 0 or not 1 <= k <= 9 for k in kernels):
            raise ValueError(f"augment.random_conv_kernels must be odd sides in 1-9, got {kernels}")


@dataclass(frozen=True, slots=True)
class PatchDataConfig:
    """``[data]`` of a PatchClass recipe: what to generate (cached by the hash of this section).

    Attributes:
        crops: obstacle-free 224 px rail crops from the embedded world (positives).
        crops_seed: world seed for the crops.
        crops_per_scene: at most this many crops from one world frame (fewer = more scenes).
        crop_size: side of the written crops in px (the seed's 224).
        negatives: 224 px non-railway images in the negative pool.
        negatives_seed: seed for `core.world.negatives.default_negatives`.
        negatives_folder: optional folder of extra non-railway photos ("" for none).
        negatives_kinds: sources of `default_negatives` drawn into the pool ("photos",
            "procedural", "scenes", "folder"; empty = the whole mixture).
        positives_folder: optional folder-format set of real rail crops added to the positives;
            where a crop has NAME_obstacle.png, its obstacle pixels on the rails are trained as
            "not railway" (annotated obstacles, or a FishyRails set for an oracle run).
        objects: rail crops with a pasted procedural obstacle (synthetic anomalies; 0 = none).
        objects_seed: seed of their obstacle bank; their world frames use `objects_seed + 1`.
        objects_bank: procedural cut-outs drawn into that bank.
        objects_groups: obstacle groups kept in the bank (empty = all).
        objects_per_frame: obstacle crops cut from one world frame (distinct crops along the
            track); 2 renders ~30 % faster per crop than 1, at fewer distinct scenes.
        object_twins: add the obstacle-free twin of every object crop (written beside it, so it
            costs no rendering) to the positives: the same rail without the obstacle.
        crop_scale: (low, high) factor on the seed's crop side (2 x rail distance), drawn
            log-uniform per crop, for the object crops and the validation set
            (`core.data.synth.write_fishy`); (1, 1) is the seed's rule. Real crops hold anything
            from a close-up of the track to mostly surroundings (rail_frac 0.16-0.52).
        objects_folder: optional FishyRails folder-format set (``fNAME`` crops with
            NAME_obstacle.png, ``cNAME`` clean twins; e.g. a line's own crops from `core adapt`):
            its obstacle crops join the object crops (the obstacle "not railway" everywhere), its
            clean crops join the positives ("" for none).
        val_fishy: FishyRails validation crops for the card's metrics and default (K, θ).
        val_seed: seed of the validation set; must differ from `crops_seed`.
    """

    crops: int = 600
    crops_seed: int = 1000
    crops_per_scene: int = 4
    crop_size: int = 224
    negatives: int = 600
    negatives_seed: int = 2000
    negatives_folder: str = ""
    negatives_kinds: tuple[str, ...] = ()
    positives_folder: str = ""
    objects: int = 0
    objects_seed: int = 3000
    objects_bank: int = 300
    objects_groups: tuple[str, ...] = ()
    objects_per_frame: int = 1
    object_twins: bool = False
    crop_scale: tuple[float, float] = (1.0, 1.0)
    objects_folder: str = ""
    val_fishy: int = 120
    val_seed: int = 900_000

    def __post_init__(self) -> None:
        if self.val_seed == self.crops_seed:
            raise ValueError("data.val_seed must differ from data.crops_seed (held-out validation)")
        if self.crops < 1 or self.negatives < 1:
            raise ValueError("data.crops and data.negatives must be >= 1")
        if self.crops_per_scene < 1:
            raise ValueError("data.crops_per_scene must be >= 1")
        if self.objects < 0 or self.objects_bank < 1:
            raise ValueError("data.objects must be >= 0 and data.objects_bank >= 1")
        if self.objects_per_frame < 1:
            raise ValueError("data.objects_per_frame must be >= 1")
        if len(self.crop_scale) != 2 or not 0 < self.crop_scale[0] <= self.crop_scale[1]:
            raise ValueError(
                f"data.crop_scale must be [low, high], 0 < low <= high, got {self.crop_scale}"
            )
        unknown_kinds = sorted(set(self.negatives_kinds) - set(NEGATIVE_KINDS))
        if unknown_kinds:
            raise ValueError(
                f"data.negatives_kinds: unknown {unknown_kinds}; known: {list(NEGATIVE_KINDS)}"
            )
        if self.object_twins and not self.objects:
            raise ValueError("data.object_twins needs data.objects > 0 (the twins are theirs)")
        if self.objects and self.objects_seed == self.val_seed:
            raise ValueError("data.objects_seed must differ from data.val_seed (held-out)")
        from core.world.obstacles import GROUPS

        unknown = sorted(set(self.objects_groups) - set(GROUPS))
        if unknown:
            raise ValueError(f"data.objects_groups: unknown {unknown}; known: {list(GROUPS)}")


@dataclass(frozen=True, slots=True)
class PatchSamplingConfig:
    """``[sampling]``: how a PatchClass training sample is drawn (seed §4.1, plus our additions).

    Attributes:
        sub_crop: side in px of the training sub-crop; K_p <= 51, so 96-128 px sees plenty of
            context at a fraction of a 224 crop's cost.
        scale_jitter: max relative zoom in or out of the sub-crop.
        negative_fraction: probability that a sample is a negative (seed: 0.5): a non-railway
            image labelled 0 inside the rail mask of a paired crop.
        negative_zoom: max zoom of negatives (seed: 224 / 112 = 2).
        pasted_fraction: probability that a positive gets negative cut-outs pasted inside it,
            labelled 0; teaches the boundary between rail and foreign objects.
        pasted_max: max number of cut-outs per pasted positive.
        pasted_size: (min, max) cut-out side as a fraction of `sub_crop`.
        pasted_soft: probability that a cut-out is feathered and brightness-matched like a
            FishyRails obstacle instead of pasted with a hard edge.
        grey: probability that a photo or clutter negative is desaturated and brought to the
            brightness of the rails it stands in for (`core.train.data.greyed`); trackless
            scenes are left alone (their grey ground would turn into ballast look-alikes).
        object_fraction: probability that a sample is one of the `data.objects` crops (a pasted
            procedural obstacle, trained as "not railway"), windowed around the obstacle; the
            other samples are negatives or positives as `negative_fraction` says.
        negative_kinds: sources of the negative pool that are drawn ("photos", "procedural",
            "scenes", "folder"; empty = all).
        obstacle_halo: rail pixels within this many crop px of a `data.objects` obstacle are
            trained as "not railway" too (0 = off): a thin obstacle (a bicycle's frame) then
            gives a blob wide enough for the density filter.
        object_weight: loss weight of a `data.objects` obstacle's pixels relative to the rail
            pixels around it (1 = every supervised pixel alike). F1 counts obstacles, not
            pixels, yet a small or thin obstacle supplies few pixels to the mean loss; a weight
            above 1 makes its pixels count more.
    """

    sub_crop: int = 112
    scale_jitter: float = 0.15
    negative_fraction: float = 0.5
    negative_zoom: float = 2.0
    pasted_fraction: float = 0.0
    pasted_max: int = 3
    pasted_size: tuple[float, float] = (0.1, 0.4)
    pasted_soft: float = 0.0
    grey: float = 0.0
    object_fraction: float = 0.0
    negative_kinds: tuple[str, ...] = ()
    obstacle_halo: int = 0
    object_weight: float = 1.0

    def __post_init__(self) -> None:
        if not self.object_weight > 0:
            raise ValueError(f"sampling.object_weight must be > 0, got {self.object_weight}")
        if not 0 <= self.obstacle_halo <= 32:
            raise ValueError(
                f"sampling.obstacle_halo must be in 0..32 px, got {self.obstacle_halo}"
            )
        if not 0.0 <= self.pasted_soft <= 1.0 or not 0.0 <= self.grey <= 1.0:
            raise ValueError("sampling.pasted_soft and grey are probabilities in [0, 1]")
        if not 0.0 <= self.object_fraction <= 1.0:
            raise ValueError("sampling.object_fraction is a probability in [0, 1]")
        if self.sub_crop < 16 or self.sub_crop % 4:
            raise ValueError(
                f"sampling.sub_crop must be a multiple of 4, >= 16, got {self.sub_crop}"
            )
        if not 0.0 <= self.negative_fraction <= 1.0 or not 0.0 <= self.pasted_fraction <= 1.0:
            raise ValueError("sampling.negative_fraction and pasted_fraction are in [0, 1]")
        if not 0.0 <= self.scale_jitter < 0.5:
            raise ValueError("sampling.scale_jitter must be in [0, 0.5)")
        lo, hi = self.pasted_size
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError("sampling.pasted_size must satisfy 0 < min <= max <= 1")


PICK_RULES = ("best", "bounded", "robust")


@dataclass(frozen=True, slots=True)
class LocalEvalConfig:
    """``[eval]`` of a detector recipe: the (K, θ) grid and how the card's default is chosen.

    Attributes:
        kernels: K_d grid searched on the validation set (odd px).
        thresholds: θ grid in (0, 1).
        pick: how the card's default (K_d, θ) is chosen on the validation set:
            "best", the F1 arg-max; "bounded", `core.evaluate.pick_setting` (the setting shown
            to flag at most 12 % of clean crops, then the most cautious within 0.02 F1);
            "robust", the same rule with the validation set's corrupted copies pooled in (each
            corruption of `pick_corruptions`, `core.robustness.robust_setting`).
        pick_corruptions: battery corruptions for "robust" (names from `core.robustness`;
            empty = the whole battery; the unchanged set always counts).
        pick_limit: validation images the corrupted runs use (spread over the set; 0 = all).
    """

    kernels: tuple[int, ...] = (7, 11, 15, 21, 29, 35, 51)
    thresholds: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(1, 20))
    pick: str = "best"
    pick_corruptions: tuple[str, ...] = ()
    pick_limit: int = 0

    def __post_init__(self) -> None:
        if self.pick not in PICK_RULES:
            raise ValueError(f"eval.pick must be one of {PICK_RULES}, got {self.pick!r}")
        if self.pick_corruptions:
            from core.robustness import select_corruptions  # raises on an unknown name

            select_corruptions(self.pick_corruptions)
        if self.pick_limit < 0:
            raise ValueError("eval.pick_limit must be >= 0")


@dataclass(frozen=True, slots=True)
class PatchClassRecipe:
    """A complete PatchClass training recipe (``kind = "patchclass"``)."""

    recipe: RecipeInfo
    model: ModelSection
    data: PatchDataConfig = PatchDataConfig()
    sampling: PatchSamplingConfig = PatchSamplingConfig()
    augment: AugmentConfig = AugmentConfig()
    train: TrainConfig = TrainConfig()
    eval: LocalEvalConfig = LocalEvalConfig()


@dataclass(frozen=True, slots=True)
class RailMaskDataConfig:
    """``[data]`` of a rail-mask recipe: full frames rendered at the working resolution.

    Attributes:
        frames: training frames.
        frames_seed: first world seed of the training frames.
        trackless_fraction: frames without any track (target all zeros).
        obstacle_fraction: frames with negative cut-outs pasted on the track and still labelled
            rail, so the proposer's mask covers obstacles standing on the track.
        zoom: max zoom into a frame (a random window of 1/zoom of the frame's side).
        val_frames: held-out frames for the card's IoU.
        val_seed: first world seed of the validation frames; disjoint from training.
        negatives_seed: seed of the negative source used for pasted cut-outs.
        frames_folder: optional folder of a user's frames (NAME.png + NAME_mask.png, resized to
            the working size) that join the world frames, e.g. a line's own (`core adapt`).
    """

    frames: int = 800
    frames_seed: int = 500_000
    trackless_fraction: float = 0.1
    obstacle_fraction: float = 0.3
    zoom: float = 1.6
    val_frames: int = 60
    val_seed: int = 800_000
    negatives_seed: int = 2000
    frames_folder: str = ""

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError("data.frames must be >= 1")
        if abs(self.val_seed - self.frames_seed) < self.frames:
            raise ValueError("data.val_seed range overlaps the training frames")
        if self.zoom < 1.0:
            raise ValueError("data.zoom must be >= 1")


@dataclass(frozen=True, slots=True)
class RailMaskRecipe:
    """A complete rail-mask training recipe (``kind = "railmask"``)."""

    recipe: RecipeInfo
    model: ModelSection
    data: RailMaskDataConfig = RailMaskDataConfig()
    augment: AugmentConfig = AugmentConfig()
    train: TrainConfig = TrainConfig()


@dataclass(frozen=True, slots=True)
class ReconstructionLossConfig:
    """``[loss]`` of an auto-encoder recipe: the generator's weighted terms (seed spec §5.3).

    L_G = mse MSE + ssim L_SSIM + gan L_adv + emd L_EMD + mi L_MI; the paper's four runs are
    mse = 1 (MSE AE), ssim = 1 (SSIM AE), gan = 1 (GAN AE) and gan = emd = mi = 1 (GAN + HIST).

    Attributes:
        mse: weight of the mean squared error (tanh space).
        ssim: weight of mean(clamp(1 - SSIM, 0, 1) / 2), data range 2.
        gan: weight of the adversarial term; > 0 trains the conditional discriminator too.
        emd: weight of the squared-CDF histogram distance (YUV, `hist_bins` soft bins).
        mi: weight of 1 - MI / H of the joint soft histograms.
        real_label: the discriminator's target for real images (one-sided smoothing, seed 0.9).
        conditional: the discriminator sees the rail mask beside the image (seed ``cgan = 1``).
        discriminator_lr: its Adam learning rate (seed 1e-4; the generator's is ``train.lr``).
        discriminator_beta1: its Adam beta1 (seed 0.5).
        hist_bins: soft histogram bins on [0, 1] (seed 256).
        hist_pixels: pixels per image the histograms are estimated on (a random subset, the same
            for output and target; "memory-aware": 4096 of 16,384 at 128 px), 0 = all.
    """

    mse: float = 0.0
    ssim: float = 0.0
    gan: float = 0.0
    emd: float = 0.0
    mi: float = 0.0
    real_label: float = 0.9
    conditional: bool = True
    discriminator_lr: float = 1e-4
    discriminator_beta1: float = 0.5
    hist_bins: int = 256
    hist_pixels: int = 4096

    def __post_init__(self) -> None:
        weights = (self.mse, self.ssim, self.gan, self.emd, self.mi)
        if min(weights) < 0 or not any(weights):
            raise ValueError("loss weights must be >= 0 and at least one > 0")
        if not 0.0 < self.real_label <= 1.0:
            raise ValueError(f"loss.real_label must be in (0, 1], got {self.real_label}")
        if self.hist_bins < 2 or self.hist_pixels < 0:
            raise ValueError("loss.hist_bins must be >= 2 and loss.hist_pixels >= 0")


@dataclass(frozen=True, slots=True)
class ReconstructionSamplingConfig:
    """``[sampling]`` of an auto-encoder recipe.

    Attributes:
        sub_crop: side of the training window, px, a multiple of 32 (the network is convolutional,
            so weights trained on 128 px windows reconstruct 224 px crops; 128 px costs a quarter
            of 224 px per image on the 2-core target).
        scale_jitter: max relative zoom of the window (the seed resized by 0.5-2x).
    """

    sub_crop: int = 128
    scale_jitter: float = 0.15

    def __post_init__(self) -> None:
        if self.sub_crop < 32 or self.sub_crop % 32:
            raise ValueError(f"sampling.sub_crop must be a multiple of 32, got {self.sub_crop}")
        if not 0.0 <= self.scale_jitter < 0.5:
            raise ValueError("sampling.scale_jitter must be in [0, 0.5)")


@dataclass(frozen=True, slots=True)
class AutoEncoderRecipe:
    """An auto-encoder recipe (``kind = "autoencoder"``): obstacle-free crops -> reconstructions.

    The ``[data]`` section is the local detector's (`PatchDataConfig`; the same values share its
    cache): the AE trains on its rail crops and, with ``object_twins``, the clean twins of the
    object crops. The card's metrics are the plain reconstruction-error detectors (mean |x - x̂|
    and 1 - SSIM, seed §6.2) on the validation set; ``[eval]`` is their (K, θ) grid.
    """

    recipe: RecipeInfo
    model: ModelSection
    loss: ReconstructionLossConfig
    data: PatchDataConfig = PatchDataConfig()
    sampling: ReconstructionSamplingConfig = ReconstructionSamplingConfig()
    augment: AugmentConfig = AugmentConfig()
    train: TrainConfig = TrainConfig()
    eval: LocalEvalConfig = LocalEvalConfig()


@dataclass(frozen=True, slots=True)
class PatchDiffSource:
    """``[reconstruction]`` of a PatchDiff recipe: whose reconstructions it compares against.

    Attributes:
        autoencoder: weights name (or ``.safetensors`` path) of the auto-encoder.
        objects: how many of the data's object crops are reconstructed and trained on (the
            reconstructions are computed once and cached; 0 = none, the seed's pairs only).
        init_local: start from these local (3-channel) weights of the same K_p: their filters
            on the image channels, zeros on the reconstruction channels, so training begins at
            the local detector and learns what the reconstruction adds ("" = fresh init, as the
            seed).
    """

    autoencoder: str
    objects: int = 600
    init_local: str = ""

    def __post_init__(self) -> None:
        if self.objects < 0:
            raise ValueError("reconstruction.objects must be >= 0")


@dataclass(frozen=True, slots=True)
class PatchDiffRecipe:
    """A PatchDiff recipe (``kind = "patchdiff"``): PatchClass on image ‖ reconstruction (§3.5).

    Samples as seed §4.1: "same" = a crop with its own reconstruction (target 1 on the rails),
    "different" = a non-railway image with the reconstruction of a railway crop (target 0 on that
    crop's rails), plus object crops with their reconstruction (obstacle 0, rail 1). The
    reconstructions are uint8, at training and test time alike (fixing seed §12.12).
    """

    recipe: RecipeInfo
    model: ModelSection
    reconstruction: PatchDiffSource
    data: PatchDataConfig = PatchDataConfig()
    sampling: PatchSamplingConfig = PatchSamplingConfig()
    augment: AugmentConfig = AugmentConfig()
    train: TrainConfig = TrainConfig()
    eval: LocalEvalConfig = LocalEvalConfig()


@dataclass(frozen=True, slots=True)
class EnsembleMembers:
    """``[ensemble]``: the PatchClass recipes whose trained networks are averaged.

    Attributes:
        members: paths of the member recipes (``.toml``, each ``kind = "patchclass"``), absolute,
            or relative to the working directory or else to the repository
            (`core.train.run.member_recipe_path`); at least two. Each is trained in turn by the
            one training loop, then their class probabilities are averaged
            (`core.models.ensemble.MeanEnsemble`).
        threads: torch intra-op threads for the ensemble's own validation (each member trains
            with its recipe's ``train.threads``).
    """

    members: tuple[str, ...]
    threads: int = 2

    def __post_init__(self) -> None:
        if len(self.members) < 2:
            raise ValueError(f"ensemble.members needs at least two recipes, got {self.members}")
        if self.threads < 1:
            raise ValueError("ensemble.threads must be >= 1")


@dataclass(frozen=True, slots=True)
class EnsembleRecipe:
    """A mean ensemble of PatchClass networks (``kind = "ensemble"``), e.g. from `core adapt`.

    The card's world validation, when no other is given, uses the first member's ``[data]``
    (its FishyRails validation set) with this recipe's ``[eval]`` grid.
    """

    recipe: RecipeInfo
    ensemble: EnsembleMembers
    eval: LocalEvalConfig = LocalEvalConfig()


Recipe = PatchClassRecipe | RailMaskRecipe | AutoEncoderRecipe | PatchDiffRecipe | EnsembleRecipe
RECIPE_KINDS: dict[str, type] = {
    "patchclass": PatchClassRecipe,
    "railmask": RailMaskRecipe,
    "autoencoder": AutoEncoderRecipe,
    "patchdiff": PatchDiffRecipe,
    "ensemble": EnsembleRecipe,
}


def _toml_value(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{where}: {value!r} has no TOML form here")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v, where) for v in value) + "]"
    if isinstance(value, Mapping):
        items = (f"{json.dumps(str(k))} = {_toml_value(v, where)}" for k, v in value.items())
        return "{" + ", ".join(items) + "}"
    raise ValueError(f"{where}: cannot write {type(value).__name__} to TOML")


def to_toml(config: Mapping[str, Mapping[str, Any]], header: str = "") -> str:
    """A recipe (``to_dict`` output: sections of plain values) as TOML text, `load_toml` round trip.

    Args:
        config: ``{section: {key: value}}``; values are booleans, numbers, strings, arrays of
            them, or tables (written inline, e.g. ``model.overrides``).
        header: comment lines put first (each prefixed with ``# ``).

    Raises:
        ValueError: a value TOML cannot hold (NaN, None, objects).
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for section, table in config.items():
        if not isinstance(table, Mapping):
            raise ValueError(f"{section}: a recipe section must be a table")
        lines += ["", f"[{section}]"]
        lines += [f"{key} = {_toml_value(v, f'{section}.{key}')}" for key, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def parse_recipe(data: Mapping[str, Any], overrides: Sequence[str] = ()) -> Recipe:
    """Build a recipe from parsed TOML, choosing the schema by ``recipe.kind``.

    Raises:
        ValueError: no or unknown kind, unknown keys, bad values, bad overrides.
    """
    info = data.get("recipe")
    kind = None
    if isinstance(info, Mapping):
        kind = info.get("kind")
    # A kind override must take effect before the schema is chosen.
    for override in overrides:
        key, _, raw = override.partition("=")
        if key.strip() == "recipe.kind":
            kind = raw.strip().strip('"')
    if kind not in RECIPE_KINDS:
        raise ValueError(
            f"recipe.kind must be one of {', '.join(map(repr, RECIPE_KINDS))}, got {kind!r}"
        )
    cls = RECIPE_KINDS[kind]
    return from_dict(cls, apply_overrides(cls, data, overrides))


def load_recipe(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Recipe:
    """Read ``weights_recipes/NAME.toml`` strictly, with dotted overrides applied."""
    try:
        return parse_recipe(load_toml(path), overrides)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err
