"""RailSem19 reader: frames, rail masks (seed §1.1) and rail polyline pairs.

Accepted layouts (ROOT is what the user passes):
    flat:      ROOT/jpgs/NAME.jpg, ROOT/uint8/NAME.png, ROOT/jsons/NAME.json
    official:  ROOT/jpgs/rs19_val/NAME.jpg, ROOT/uint8/rs19_val/NAME.png,
               ROOT/jsons/rs19_val/NAME.json
               (also with ROOT one level above, i.e. ROOT/rs19_val/jpgs/rs19_val/...)

Rail mask: a pixel is rail if its id is in {3 tram-track, 12 rail-track, 17 rail-raised,
18 rail-embedded}; trackbed (15) and on-rails (16) are not. Frames with no id-12 pixel are skipped,
as in the seed (tram-only frames do not count). Pairs: every JSON object with a ``polyline-pair``
key, element 0 the left rail, element 1 the right one; the object's label is not checked.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.data.crops import PolylinePair

RAIL_IDS = (3, 12, 17, 18)
RAIL_TRACK_ID = 12


def rail_mask_from_ids(ids: np.ndarray) -> np.ndarray:
    """(H, W) uint8 id map -> (H, W) uint8 {0, 1} rail mask (ids 3, 12, 17, 18)."""
    return np.isin(ids, RAIL_IDS).astype(np.uint8)


def read_pairs(path: str | Path) -> list[PolylinePair]:
    """Rail polyline pairs of a RailSem19 JSON file.

    Raises:
        ValueError: not JSON, no "objects" list, or a malformed polyline-pair.
    """
    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable RailSem19 JSON ({err})") from err
    objects = record.get("objects") if isinstance(record, dict) else None
    if not isinstance(objects, list):
        raise ValueError(f"{path}: expected a JSON object with an 'objects' list")
    pairs = []
    for obj in objects:
        if not isinstance(obj, dict) or "polyline-pair" not in obj:
            continue
        pair = obj["polyline-pair"]
        if not isinstance(pair, list) or len(pair) != 2:
            raise ValueError(f"{path}: a polyline-pair must hold two polylines")
        try:
            left, right = (np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pair)
        except (ValueError, TypeError) as err:
            raise ValueError(f"{path}: a polyline-pair holds non-numeric points") from err
        if len(left) and len(right):
            pairs.append(PolylinePair(left, right))
    return pairs


@dataclass(frozen=True)
class RailSem19Frame:
    """One RailSem19 frame.

    Attributes:
        name: e.g. "rs07500".
        image: (H, W, 3) uint8.
        ids: (H, W) uint8 semantic ids.
        rail_mask: (H, W) uint8 {0, 1}.
        pairs: rail polyline pairs, frame px.
    """

    name: str
    image: np.ndarray
    ids: np.ndarray
    rail_mask: np.ndarray
    pairs: list[PolylinePair]

    @property
    def frame_size(self) -> tuple[int, int]:
        return self.image.shape[1], self.image.shape[0]


def _layout(root: Path) -> tuple[Path, Path, Path]:
    for base in (root, root / "rs19_val"):
        for sub in ("", "rs19_val"):
            dirs = tuple(
                base / kind / sub if sub else base / kind for kind in ("jpgs", "uint8", "jsons")
            )
            if all(d.is_dir() for d in dirs) and any(dirs[0].glob("*.jpg")):
                return dirs  # type: ignore[return-value]
    raise FileNotFoundError(
        f"{root}: not a RailSem19 folder; expected jpgs/, uint8/ and jsons/ with the frames "
        "directly inside or inside rs19_val/ subfolders"
    )


class RailSem19:
    """Streaming RailSem19 reader over frame names in [start, end] (inclusive, by name).

    Args:
        root: dataset folder (see the module docstring for the layouts).
        start, end: optional name range, e.g. "rs07500".."rs08499" (the seed's FishyRails range).
    """

    def __init__(
        self, root: str | Path, *, start: str | None = None, end: str | None = None
    ) -> None:
        self.root = Path(root)
        self.jpgs, self.uint8, self.jsons = _layout(self.root)
        names = sorted(p.stem for p in self.jpgs.glob("*.jpg"))
        self.names = [
            n for n in names if (start is None or n >= start) and (end is None or n <= end)
        ]
        if not self.names:
            raise FileNotFoundError(f"{self.root}: no frames in the name range {start}..{end}")

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index: int) -> RailSem19Frame:
        from core.io.images import ImageError, read_image, read_label

        name = self.names[index]
        image = read_image(self.jpgs / f"{name}.jpg")
        ids_path = self.uint8 / f"{name}.png"
        json_path = self.jsons / f"{name}.json"
        if not ids_path.exists() or not json_path.exists():
            raise ImageError(
                f"{name}: missing {ids_path.name} in uint8/ or {json_path.name} in jsons/"
            )
        ids = read_label(ids_path)
        if ids.shape != image.shape[:2]:
            raise ImageError(
                f"{name}: id map {ids.shape} and image {image.shape[:2]} differ in size"
            )
        return RailSem19Frame(name, image, ids, rail_mask_from_ids(ids), read_pairs(json_path))

    def frames(self) -> Iterator[RailSem19Frame]:
        """Stream the frames that have rail-track (id 12) pixels; the others are skipped."""
        for i in range(len(self)):
            frame = self[i]
            if np.any(frame.ids == RAIL_TRACK_ID):
                yield frame
