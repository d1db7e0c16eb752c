"""Stand-ins for the app tests: untrained stub weights, fast fake world samples, tiny datasets.

Untrained networks give meaningless but valid maps, which is all a UI test needs, and they make the
tests independent of the (slowly trained) shipped weights. Core functions that are not finished
yet, or too slow to call before every test (rendering a world scene takes seconds), get small
stand-ins with the same signature and output types.
"""

from __future__ import annotations

import importlib
import io
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
STUB_RECEPTIVE_FIELDS = (13, 21)


def _stub_card(receptive_field: int) -> dict:
    from core.config import load_recipe, to_dict

    recipe = ROOT / "weights_recipes" / f"local_rf{receptive_field}.toml"
    return {
        "model": f"patchclass_k{receptive_field}",
        # The real recipe, so `core adapt` can fine-tune a stub as it would the shipped weights.
        "resolved_config": to_dict(load_recipe(recipe)),
        "description": f"Untrained stub, K_p = {receptive_field} (tests only).",
        "localise": {"density_kernel": 11, "threshold": 0.5},
        "metrics": {"fishy_val": {"seed": 900000, "auroc": 0.5, "f1_best": 0.4}},
        "recipe": {"name": f"local_rf{receptive_field}"},
    }


def write_stub_weights(folder: Path) -> Path:
    """Save untrained local nets (and a rail-mask net when registered) as shipped-style weights."""
    import torch

    from core.io.weights import save_weights
    from core.models import create_model, list_models

    torch.manual_seed(0)
    folder.mkdir(parents=True, exist_ok=True)
    for k_p in STUB_RECEPTIVE_FIELDS:
        model = create_model(f"patchclass_k{k_p}").eval()
        save_weights(model, _stub_card(k_p), folder / f"local_rf{k_p}.safetensors")
    if "railmask_unet" in list_models():
        model = create_model("railmask_unet").eval()
        save_weights(model, {"model": "railmask_unet"}, folder / "railmask.safetensors")
    return folder


# ---------------------------------------------------------------------------------------------
# Stand-ins for core modules that are not written yet


@dataclass(frozen=True)
class _DemoFrame:
    image: np.ndarray
    rail_mask: np.ndarray
    label: np.ndarray
    obstacle_box: tuple[int, int, int, int] | None
    record: dict


def fake_demo_frame(seed, *, width=1920, height=1080, with_obstacle=True):
    rng = np.random.default_rng(seed)
    image = rng.integers(90, 140, size=(height, width, 3), dtype=np.uint8)
    rows = np.arange(height)[:, None]
    cols = np.arange(width)[None, :]
    horizon = height // 3
    spread = np.clip((rows - horizon) / (height - horizon), 0, 1) * width * 0.25
    centre = width / 2
    mask = ((rows > horizon) & (np.abs(cols - centre) <= spread)).astype(np.uint8)
    image[mask > 0] = (110, 100, 90)
    box = None
    if with_obstacle:
        side = max(12, height // 12)
        top, left = int(height * 0.7), int(centre - side / 2)
        box = (left, top, left + side, top + side)
        image[top : top + side, left : left + side] = (200, 30, 30)
    label = mask.copy()
    return _DemoFrame(image, mask, label, box, {"seed": seed})


def fake_write_fishy(out_dir, n, seed, **_ignored):
    """Stand-in for `core.data.synth.write_fishy`: n pairs of 224 crops in the folder format."""
    from core.io.images import write_png

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for index in range(n):
        frame = fake_demo_frame(seed + index, width=448, height=448)
        image, mask = frame.image[224:, 112:336].copy(), frame.rail_mask[224:, 112:336].copy()
        name = f"{index:06d}_00"
        write_png(out_dir / f"c{name}.png", image)
        write_png(out_dir / f"c{name}_mask.png", mask)
        (out_dir / f"c{name}.txt").write_text("0 0 0 0 0\n")
        image[90:130, 92:132] = (200, 30, 30)
        write_png(out_dir / f"f{name}.png", image)
        write_png(out_dir / f"f{name}_mask.png", mask)
        (out_dir / f"f{name}.txt").write_text("1 92 90 132 130\n")


def fake_propose_rail_mask(image, weights="railmask", **modes):
    height, width = image.shape[:2]
    mask = np.zeros((height, width), np.uint8)
    mask[height // 3 :, width // 4 : 3 * width // 4] = 1
    return mask


def _importable(name: str) -> bool:
    try:
        importlib.import_module(name)
    except ModuleNotFoundError:
        return False
    return True


# (module, function, stand-in, modules the real function needs at call time)
_STAND_INS = (
    (
        "core.data.synth",
        "make_demo_frame",
        fake_demo_frame,
        ("core.world.render", "core.world.scene", "core.world.obstacles", "core.data.fishyrails"),
    ),
    (
        "core.data.synth",
        "write_fishy",
        fake_write_fishy,
        ("core.world.render", "core.world.scene", "core.world.obstacles", "core.data.fishyrails"),
    ),
    ("core.detect.railmask", "propose_rail_mask", fake_propose_rail_mask, ()),
)


def use_fast_world(monkeypatch: pytest.MonkeyPatch) -> None:
    """Replace the world renderer's sample generators by instant stand-ins.

    A real world crop takes seconds to render and the caches are cleared before every test, so
    only the tests that check the real samples (marked by not using this) pay for it.
    """
    import core.data.synth

    monkeypatch.setattr(core.data.synth, "make_demo_frame", fake_demo_frame)
    monkeypatch.setattr(core.data.synth, "write_fishy", fake_write_fishy)


def install_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Swap in a stand-in wherever a core function or what it needs cannot be imported yet."""
    for name, function, stand_in, needs in _STAND_INS:
        if _importable(name):
            if not all(_importable(need) for need in needs):
                monkeypatch.setattr(importlib.import_module(name), function, stand_in)
            continue
        module = types.ModuleType(name)
        setattr(module, function, stand_in)
        monkeypatch.setitem(sys.modules, name, module)
        parent_name, _, child = name.rpartition(".")
        monkeypatch.setattr(importlib.import_module(parent_name), child, module, raising=False)


def write_folder_dataset(folder: Path, count: int = 4) -> Path:
    """A tiny folder-format set: noise crops with a rail band; odd ones hold a white box."""
    from core.io.images import write_png

    folder.mkdir(parents=True, exist_ok=True)
    for index in range(count):
        rng = np.random.default_rng(index)
        image = rng.integers(60, 160, size=(96, 96, 3), dtype=np.uint8)
        mask = np.zeros((96, 96), np.uint8)
        mask[:, 30:66] = 1
        obstacle = np.zeros((96, 96), np.uint8)
        label = "0 0 0 0 0"
        if index % 2:
            image[40:56, 40:56] = 255
            obstacle[40:56, 40:56] = 1
            label = "1 40 40 56 56"
        write_png(folder / f"s{index}.png", image)
        write_png(folder / f"s{index}_mask.png", mask)
        write_png(folder / f"s{index}_obstacle.png", obstacle)
        (folder / f"s{index}.txt").write_text(label + "\n")
    return folder


def png_bytes(array: np.ndarray, format: str = "PNG") -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format=format)
    return buffer.getvalue()


def write_line_frames(folder: Path, count: int = 6, size: tuple[int, int] = (480, 270)) -> Path:
    """Obstacle-free "frames of a line": a straight track narrowing to a horizon, exact masks."""
    from core.io.images import write_png

    width, height = size
    horizon = int(0.4 * height)
    for index in range(count):
        rng = np.random.default_rng(index)
        image = rng.integers(60, 120, (height, width, 3), dtype=np.uint8)
        mask = np.zeros((height, width), np.uint8)
        for y in range(horizon, height):
            half = 4 + (y - horizon) / (height - horizon) * 0.25 * width
            left, right = int(width / 2 - half), int(width / 2 + half)
            mask[y, left:right] = 1
            image[y, left:right] = (150, 140, 130)
            image[y, left : left + 3] = image[y, right - 3 : right] = 220
        write_png(folder / f"frame{index:02d}.png", image)
        write_png(folder / f"frame{index:02d}_mask.png", mask)
    return folder


def write_global_weights(folder: Path, *, patchdiff: bool = True) -> None:
    """An untrained auto-encoder ``ae_test`` and a PatchDiff ``patchdiff_test`` compared with it."""
    import torch

    from core.io.weights import save_weights
    from core.models import create_model

    torch.manual_seed(0)
    folder.mkdir(parents=True, exist_ok=True)
    ae = create_model("autoencoder").eval()
    save_weights(ae, {"model": "autoencoder"}, folder / "ae_test.safetensors")
    if patchdiff:
        net = create_model("patchclass_k21", in_channels=6).eval()
        card = {
            "model": "patchclass_k21",
            "autoencoder": "ae_test",
            "localise": {"density_kernel": 11, "threshold": 0.5},
        }
        save_weights(net, card, folder / "patchdiff_test.safetensors")
