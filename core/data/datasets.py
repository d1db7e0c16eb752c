"""Streaming, torch-free datasets: ``len(ds)`` and ``ds[i] -> sample``; nothing loads a whole set.

A training loop wraps these in whatever loader it likes (core.train.data). Random-access sets that
draw data (world crops, negatives) seed a fresh generator from (seed, index), so ``ds[i]`` is the
same whatever order the items are asked in.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.data.crops import CropBox, crop_boxes_from_pairs, cut_crop
from core.data.folder import FolderDataset, Sample

__all__ = [
    "CropSample",
    "FolderDataset",
    "ImageFolder",
    "NegativeImages",
    "RailSem19Crops",
    "Sample",
    "WorldCrops",
]


@dataclass(frozen=True)
class CropSample:
    """A rail crop: (out, out, 3) uint8 image, (out, out) uint8 {0, 1} rail mask, its frame box."""

    name: str
    image: np.ndarray
    rail_mask: np.ndarray
    box: CropBox


class ImageFolder:
    """Plain images in a folder (or its tree), sorted by path; ``ds[i] -> (name, image)``."""

    def __init__(self, root: str | Path, *, recursive: bool = False) -> None:
        from core.io.images import IMAGE_SUFFIXES, ImageError, list_images

        self.root = Path(root)
        if recursive:
            if not self.root.is_dir():
                raise ImageError(f"{self.root}: not a folder")
            self.paths = sorted(
                p
                for p in self.root.rglob("*")
                if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
            )
        else:
            self.paths = list_images(self.root)
        if not self.paths:
            raise ImageError(f"{self.root}: no images found")

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> tuple[str, np.ndarray]:
        from core.io.images import read_image

        path = self.paths[index]
        return str(path.relative_to(self.root).with_suffix("")), read_image(path)


class RailSem19Crops:
    """RailSem19Cropped on the fly: seed-§1.3 crops of RailSem19 frames.

    The crop index is built from the JSON polylines and the frame size only (no image decoding);
    frames without rail-track pixels (id 12) are *not* filtered here, because that needs the id map
    of every frame; `core.data.synth.write_railsem19_crops` does filter them.

    Args:
        root: RailSem19 folder (see core.data.railsem19).
        start, end: frame name range (default the seed's training range).
        out: crop side; min_side: smallest source side.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        start: str | None = "rs00000",
        end: str | None = "rs07499",
        out: int = 224,
        min_side: int = 128,
    ) -> None:
        from PIL import Image

        from core.data.railsem19 import RailSem19, read_pairs

        self.frames = RailSem19(root, start=start, end=end)
        self.out = out
        self.index: list[tuple[int, int, CropBox]] = []
        for i, name in enumerate(self.frames.names):
            with Image.open(self.frames.jpgs / f"{name}.jpg") as img:  # header only
                size = img.size
            pairs = read_pairs(self.frames.jsons / f"{name}.json")
            boxes = crop_boxes_from_pairs(pairs, size, min_side=min_side)
            self.index.extend((i, k, b) for k, b in enumerate(boxes))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, index: int) -> CropSample:
        frame_index, k, box = self.index[index]
        frame = self.frames[frame_index]
        return CropSample(
            f"{frame.name}_{k:02d}",
            cut_crop(frame.image, box, self.out),
            cut_crop(frame.rail_mask, box, self.out, nearest=True),
            box,
        )


class WorldCrops:
    """Obstacle-free crops of world scenes along main and side tracks, rendered on demand.

    ``ds[i]`` samples scene seeds from (seed, i) until one has a rail crop, picks one crop at random
    and renders only that window (~0.1 s at 224).
    """

    def __init__(
        self,
        n: int,
        seed: int,
        *,
        out: int = 224,
        size: tuple[int, int] = (1920, 1080),
        min_side: int = 128,
    ) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n, self.seed, self.out, self.size, self.min_side = (
            int(n),
            int(seed),
            out,
            size,
            min_side,
        )

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> CropSample:
        from core.data.synth import world_renderer

        sample_scene, render, rail_pairs = world_renderer()
        if not 0 <= index < self.n:
            raise IndexError(index)
        rng = np.random.default_rng([self.seed, index])
        width, height = self.size
        for _ in range(100):
            spec = sample_scene(int(rng.integers(2**31 - 1)), width=width, height=height)
            boxes = crop_boxes_from_pairs(
                rail_pairs(spec), self.size, min_side=self.min_side, main_only=False
            )
            if boxes:
                break
        else:
            raise ValueError("100 world scenes in a row gave no rail crop")
        k = int(rng.integers(len(boxes)))
        rendered = render(spec, window=boxes[k].box, out_size=(self.out, self.out))
        return CropSample(
            f"world{index:07d}_{k:02d}",
            rendered.image,
            rendered.rail_mask.astype(np.uint8),
            boxes[k],
        )


class NegativeImages:
    """``ds[i]``: a negative image drawn from `source` with a generator seeded by (seed, i).

    Sources that keep a pool (trackless scenes) fill it in the order items are asked for, so only
    pool-free sources are order-independent.
    """

    def __init__(self, source, n: int, seed: int, *, size: int = 224) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.source, self.n, self.seed, self.size = source, int(n), int(seed), int(size)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> np.ndarray:
        if not 0 <= index < self.n:
            raise IndexError(index)
        return self.source.sample(np.random.default_rng([self.seed, index]), self.size)
