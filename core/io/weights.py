"""Network weights as safetensors with a JSON card side by side; never a pickle.

``weights_recipes/NAME.safetensors`` holds the state dict, ``weights_recipes/NAME.json`` the card:
what built it (``model``, ``model_config``), how it was trained (``recipe``, ``resolved_config``,
``data``, ``seed``), what it scores (``metrics``) and its default detection setting (``localise``).
The card's ``sha256`` is the hash of the safetensors file, checked on every load.

Loading is strict: a file whose tensors do not match the rebuilt model's names and shapes exactly
is refused (the seed loaded with ``strict=False`` and silently ran half-random networks, §12.26).
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from core.io.images import write_bytes

WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "weights_recipes"
FORMAT = "railsight-weights/1"
SUFFIX = ".safetensors"
# The detector every command, page and adaptation uses unless told otherwise (one place to change):
# the paper's and the design card's K_p = 21. docs/BENCHMARKS.md ("The corruption battery across
# K_p") has the figures a change of default would rest on.
DEFAULT_DETECTOR = "local_rf21"
# A safetensors header is JSON; anything much bigger than this is not one of our files.
_MAX_HEADER_BYTES = 100_000_000


class WeightsError(ValueError):
    """A weights file or card that cannot be used, with the reason."""


@dataclass(frozen=True)
class LoadedWeights:
    """A network rebuilt from its card and loaded strictly.

    Attributes:
        model: the ``torch.nn.Module`` in eval mode.
        card: the parsed JSON card.
        path: the safetensors file it came from.
    """

    model: Any
    card: dict[str, Any]
    path: Path


def card_path(weights_path: str | os.PathLike) -> Path:
    """The card beside a weights file: ``NAME.safetensors`` -> ``NAME.json``."""
    return Path(weights_path).with_suffix(".json")


def user_weights_dir() -> Path:
    """Where weights a user makes (`core adapt`, the app's Train page) live, beside the shipped.

    ``RAILSIGHT_USER_WEIGHTS`` when set, else ``runs/weights`` in the repository. Names there are
    found by `resolve_weights` like shipped ones; a shipped name always wins.
    """
    default = WEIGHTS_DIR.parent / "runs" / "weights"
    return Path(os.environ.get("RAILSIGHT_USER_WEIGHTS", default)).resolve()


def _names_in(folder: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob(f"*{SUFFIX}") if card_path(p).is_file())


def list_weights(*, include_user: bool = True) -> list[str]:
    """Names of the weights with a card: shipped (``weights_recipes/``), then the user's.

    Args:
        include_user: also list `user_weights_dir` (names that shadow a shipped one are left
            out: the shipped file is what that name loads).
    """
    shipped = _names_in(WEIGHTS_DIR)
    if not include_user:
        return shipped
    return shipped + [n for n in _names_in(user_weights_dir()) if n not in set(shipped)]


def is_shipped(name: str) -> bool:
    """True when `name` is one of the weights in ``weights_recipes/``."""
    return name in _names_in(WEIGHTS_DIR)


def resolve_weights(name_or_path: str | os.PathLike) -> Path:
    """Turn a weights name ("local_rf21", or a user's) or a ``.safetensors`` path into a path.

    A name is looked up in ``weights_recipes/`` first, then in `user_weights_dir`.

    Raises:
        FileNotFoundError: no such name or file (the message lists the known names).
        WeightsError: a path that is not a ``.safetensors`` file.
    """
    text = os.fspath(name_or_path)
    is_name = os.sep not in text and "/" not in text and not text.endswith(SUFFIX)
    if is_name:
        for folder in (WEIGHTS_DIR, user_weights_dir()):
            path = folder / f"{text}{SUFFIX}"
            if path.is_file():
                return path
        known = ", ".join(list_weights()) or "none"
        raise FileNotFoundError(f"no weights named {text!r}; known: {known}")
    path = Path(text)
    if path.suffix != SUFFIX:
        raise WeightsError(
            f"{path}: weights must be a {SUFFIX} file; RailSight never loads pickled checkpoints"
        )
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such weights file")
    return path


def load_card(name_or_path: str | os.PathLike) -> dict[str, Any]:
    """Read the JSON card of shipped or local weights.

    Raises:
        FileNotFoundError: the weights or the card is missing.
        WeightsError: the card is not valid JSON or lacks the required keys.
    """
    path = resolve_weights(name_or_path)
    cpath = card_path(path)
    if not cpath.is_file():
        raise FileNotFoundError(
            f"{path}: its card {cpath.name} is missing; cannot rebuild the model"
        )
    try:
        card = json.loads(cpath.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise WeightsError(f"{cpath}: not a valid JSON card ({err})") from err
    if not isinstance(card, dict):
        raise WeightsError(f"{cpath}: a card must be a JSON object")
    missing = [k for k in ("model", "model_config", "sha256") if k not in card]
    if missing:
        raise WeightsError(f"{cpath}: card lacks {', '.join(missing)}")
    return card


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _check_safetensors_bytes(data: bytes, where: Path) -> None:
    # Recognise the common wrong files by their magic so the message says what they are.
    if data[:2] == b"PK" or data[:1] == b"\x80":
        raise WeightsError(
            f"{where}: this is a pickled PyTorch checkpoint, not safetensors; RailSight never "
            "unpickles files (convert it with safetensors.torch.save_file on a trusted machine)"
        )
    if len(data) < 8:
        raise WeightsError(f"{where}: too short to be a safetensors file ({len(data)} bytes)")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > min(_MAX_HEADER_BYTES, len(data) - 8) or data[8:9] != b"{":
        raise WeightsError(f"{where}: not a safetensors file (bad header)")


def read_state_dict(path: str | os.PathLike) -> tuple[dict[str, Any], str]:
    """Read a safetensors file into CPU tensors; returns (state dict, sha256 of the bytes).

    Raises:
        WeightsError: not a safetensors file, or corrupt.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    path = Path(path)
    data = path.read_bytes()
    _check_safetensors_bytes(data, path)
    try:
        state = load(data)
    except (SafetensorError, ValueError, RuntimeError) as err:
        raise WeightsError(f"{path}: corrupt safetensors file ({err})") from err
    return state, hashlib.sha256(data).hexdigest()


def check_state_dict(model: Any, state: dict[str, Any], where: str) -> None:
    """Refuse a state dict whose names or shapes differ from the model's, saying which.

    Raises:
        WeightsError: missing, unexpected or mis-shaped tensors.
    """
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [
        f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    problems = []
    if missing:
        problems.append(f"missing {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    if unexpected:
        problems.append(
            f"unexpected {', '.join(unexpected[:5])}{' ...' if len(unexpected) > 5 else ''}"
        )
    if shapes:
        problems.append(f"wrong shapes {'; '.join(shapes[:5])}")
    if problems:
        raise WeightsError(f"{where}: tensors do not match the model: {' / '.join(problems)}")


def save_weights(
    model: Any, card: dict[str, Any], path: str | os.PathLike, *, storage: str = "float32"
) -> Path:
    """Write ``path`` (safetensors) and its card ``path.with_suffix(".json")``, both atomically.

    ``storage = "float16"`` stores floating tensors at half precision (the auto-encoders: 6.6 MB
    instead of 13 MB each); `load_weights` casts them back to the model's float32. The card
    records it as ``storage_dtype``. Round the model first (`round_to_float16`) so the metrics
    measured before saving are the stored weights' own.

    The card is completed with ``name``, ``format``, ``model`` (from ``model.model_name`` unless
    given), ``model_config``, ``num_params``, ``receptive_field`` (local nets), ``sha256`` and
    ``created``; other keys are kept as given and must be JSON-serialisable.

    Returns:
        The safetensors path.
    """
    from safetensors.torch import save

    from core.models.registry import model_config

    path = Path(path)
    if path.suffix != SUFFIX:
        raise WeightsError(f"{path}: weights must be saved as a {SUFFIX} file")
    if storage not in ("float32", "float16"):
        raise WeightsError(f"storage must be float32 or float16, got {storage!r}")
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if storage == "float16":
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    data = save(state, metadata={"format": FORMAT})
    write_bytes(path, data)
    name = card.get("model", getattr(model, "model_name", None))
    if name is None:
        raise WeightsError("the card needs 'model' (a registry name) for a model not built by name")
    full: dict[str, Any] = {"name": card.get("name", path.stem), "format": FORMAT, "model": name}
    full["model_config"] = model_config(model)
    if hasattr(model, "receptive_field"):
        full["receptive_field"] = int(model.receptive_field)
    full["num_params"] = sum(p.numel() for p in model.parameters())
    full.update({k: v for k, v in card.items() if k not in full})
    full["storage_dtype"] = storage
    full["sha256"] = hashlib.sha256(data).hexdigest()
    full.setdefault("created", datetime.now(UTC).isoformat(timespec="seconds"))
    text = json.dumps(full, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    write_bytes(card_path(path), text.encode("utf-8"))
    return path


def round_to_float16(model: Any) -> Any:
    """Round every floating parameter and buffer to float16 precision, in place (stays float32).

    After this, saving with ``storage="float16"`` loses nothing: the stored model is the one
    that was validated.
    """
    import torch

    with torch.no_grad():
        for tensor in [*model.parameters(), *model.buffers()]:
            if tensor.is_floating_point():
                tensor.copy_(tensor.half().float())
    return model


def load_weights(
    name_or_path: str | os.PathLike, *, device: str = "cpu", verify: bool = True
) -> LoadedWeights:
    """Rebuild the network named on the card and load its tensors strictly.

    Args:
        name_or_path: a shipped name ("local_rf21", see `list_weights`) or a ``.safetensors`` path.
        device: where the model goes.
        verify: check the file's sha256 against the card's.

    Raises:
        FileNotFoundError: no such weights, or no card beside them.
        WeightsError: not safetensors, corrupt, sha256 mismatch, or tensors not matching the model.
        KeyError: the card names a model that is not registered.
    """
    from core.models import create_model

    path = resolve_weights(name_or_path)
    state, digest = read_state_dict(path)  # refuse a pickle before anything else
    card = load_card(path)
    if verify and digest != card["sha256"]:
        raise WeightsError(
            f"{path}: sha256 {digest[:12]}... does not match its card "
            f"({str(card['sha256'])[:12]}...); "
            "the file was changed or belongs to another card"
        )
    try:
        model = create_model(card["model"], **card["model_config"])
    except ValueError as err:
        raise WeightsError(f"{card_path(path)}: bad model_config ({err})") from err
    check_state_dict(model, state, str(path))
    # float16-stored weights (``storage_dtype``) are copied into the float32 model.
    model.load_state_dict(state, strict=True)
    return LoadedWeights(model=model.to(device).eval(), card=card, path=path)
