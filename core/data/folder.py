"""The seed's folder format for evaluation and training crops (seed §10).

Per sample NAME:
    NAME.png           RGB image (other image suffixes are read too)
    NAME_mask.png      rail mask, 0/1 or 0/255 (the obstacle-free rail mask)
    NAME_obstacle.png  optional obstacle mask, 0/1 (the whole object, also off the rails)
    NAME.txt           "flag left top right bottom": flag 0/1, box right/bottom exclusive, all zeros
                       when flag = 0 (FishyRails crops: the box of the in-rail obstacle pixels)
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MASK_SUFFIX = "_mask.png"
OBSTACLE_SUFFIX = "_obstacle.png"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


@dataclass(frozen=True)
class Sample:
    """One folder-format sample.

    Attributes:
        name: file stem.
        image: (H, W, 3) uint8.
        rail_mask: (H, W) uint8 {0, 1}, or None when the folder has no masks and none is required.
        obstacle_mask: (H, W) uint8 {0, 1} or None.
        has_obstacle: the flag.
        box: (left, top, right, bottom) exclusive, or None when there is no obstacle.
    """

    name: str
    image: np.ndarray
    rail_mask: np.ndarray | None
    obstacle_mask: np.ndarray | None
    has_obstacle: bool
    box: tuple[int, int, int, int] | None


def bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """PIL-getbbox-style (left, top, right, bottom), exclusive, of the non-zero pixels, or None."""
    ys, xs = np.nonzero(np.asarray(mask))
    if len(xs) == 0:
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def format_label(has_obstacle: bool, box: tuple[int, int, int, int] | None) -> str:
    """The NAME.txt line."""
    if has_obstacle and box is None:
        raise ValueError("a sample with an obstacle needs a box")
    values = [1, *box] if has_obstacle and box is not None else [0, 0, 0, 0, 0]
    return " ".join(str(int(v)) for v in values) + "\n"


def parse_label(
    text: str, size: tuple[int, int], source: str = "label"
) -> tuple[bool, tuple | None]:
    """Parse "flag left top right bottom" and check it against the image size (W, H).

    Raises:
        ValueError: not 5 integers, flag not 0/1, a flag-0 line with a box, or a box outside the
            image or empty.
    """
    parts = text.split()
    if len(parts) != 5:
        raise ValueError(
            f"{source}: expected 'flag left top right bottom' (5 integers), got {text!r}"
        )
    try:
        flag, left, top, right, bottom = (int(p) for p in parts)
    except ValueError as err:
        raise ValueError(f"{source}: values must be integers, got {text.strip()!r}") from err
    if flag not in (0, 1):
        raise ValueError(f"{source}: flag must be 0 or 1, got {flag}")
    if flag == 0:
        if any((left, top, right, bottom)):
            raise ValueError(f"{source}: flag 0 must have an all-zero box, got {text.strip()!r}")
        return False, None
    width, height = size
    if not (0 <= left < right <= width and 0 <= top < bottom <= height):
        raise ValueError(
            f"{source}: box {(left, top, right, bottom)} is empty or outside the {width}x{height} "
            "image (right/bottom are exclusive)"
        )
    return True, (left, top, right, bottom)


def _check_name(name: str) -> str:
    if not NAME_PATTERN.match(name) or name.endswith(("_mask", "_obstacle")) or ".." in name:
        raise ValueError(
            f"bad sample name {name!r}: use letters, digits, '_', '-', '.', not ending in "
            "_mask/_obstacle"
        )
    return name


class FolderDataset:
    """Stream the samples of a folder-format directory (nothing is decoded before it is asked for).

    Args:
        root: the folder.
        require_mask: a missing NAME_mask.png is an error (else rail_mask is None).
        require_labels: a missing NAME.txt (with no NAME_obstacle.png to derive it from) is an
            error (else the sample counts as obstacle-free).

    Raises:
        ImageError: `root` is not a folder or holds no images.
    """

    def __init__(
        self, root: str | Path, *, require_mask: bool = True, require_labels: bool = True
    ) -> None:
        from core.io.images import ImageError, list_images

        # Absolute from here on: resolve_under() joins relative paths onto the root, so a root
        # given relative to the working directory would otherwise be joined twice.
        self.root = Path(root).resolve()
        self.require_mask = require_mask
        self.require_labels = require_labels
        self.paths = list_images(self.root, exclude_suffixes=(MASK_SUFFIX, OBSTACLE_SUFFIX))
        if not self.paths:
            raise ImageError(f"{self.root}: no images in folder-format directory")
        stems = [p.stem for p in self.paths]
        dupes = sorted({s for s in stems if stems.count(s) > 1})
        if dupes:
            raise ImageError(f"{self.root}: several images share a name: {dupes[:5]}")

    @property
    def names(self) -> list[str]:
        return [p.stem for p in self.paths]

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, index: int) -> Sample:
        from core.io.images import ImageError, read_image, read_mask, resolve_under

        path = self.paths[index]
        name = path.stem
        image = read_image(resolve_under(self.root, path))
        shape = image.shape[:2]
        mask_path = self.root / f"{name}{MASK_SUFFIX}"
        rail_mask = None
        if mask_path.exists():
            rail_mask = read_mask(resolve_under(self.root, mask_path), expected_shape=shape)
        elif self.require_mask:
            raise ImageError(f"{path}: no rail mask {mask_path.name} beside it")
        obstacle_path = self.root / f"{name}{OBSTACLE_SUFFIX}"
        obstacle = None
        if obstacle_path.exists():
            obstacle = read_mask(resolve_under(self.root, obstacle_path), expected_shape=shape)
        label_path = self.root / f"{name}.txt"
        if label_path.exists():
            text = resolve_under(self.root, label_path).read_text(encoding="utf-8")
            has_obstacle, box = parse_label(text, (shape[1], shape[0]), str(label_path))
        elif obstacle is not None:
            box = bbox(obstacle)
            has_obstacle = box is not None
        elif self.require_labels:
            raise ImageError(f"{path}: no label file {label_path.name} beside it")
        else:
            has_obstacle, box = False, None
        return Sample(name, image, rail_mask, obstacle, has_obstacle, box)


def write_sample(root: str | Path, sample: Sample) -> Path:
    """Write a sample atomically in the folder format. Returns the image path.

    Raises:
        ValueError: bad name, shapes that differ, mask values other than 0/1, or an inconsistent
            flag/box.
    """
    from core.io.images import write_png, write_text

    name = _check_name(sample.name)
    image = np.asarray(sample.image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{name}: image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    shape = image.shape[:2]
    masks = {MASK_SUFFIX: sample.rail_mask, OBSTACLE_SUFFIX: sample.obstacle_mask}
    for suffix, mask in masks.items():
        if mask is None:
            continue
        mask = np.asarray(mask)
        if mask.shape != shape:
            raise ValueError(f"{name}{suffix}: shape {mask.shape} differs from the image {shape}")
        if mask.dtype != np.uint8 or mask.max(initial=0) > 1:
            raise ValueError(f"{name}{suffix}: masks must be uint8 with values 0/1")
    box = sample.box
    if sample.has_obstacle and box is None and sample.obstacle_mask is not None:
        box = bbox(sample.obstacle_mask)
    label = format_label(sample.has_obstacle, box)
    parse_label(label, (shape[1], shape[0]), name)  # the same checks as the reader
    root = Path(root)
    path = write_png(root / f"{name}.png", image)
    for suffix, mask in masks.items():
        if mask is not None:
            write_png(root / f"{name}{suffix}", np.asarray(mask))
    write_text(root / f"{name}.txt", label)
    return path
