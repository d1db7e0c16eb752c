"""A folder being labelled: image list with status, versioned loads, safe saves with history.

The folder is in the seed's folder format (`core.data.folder`): for each image NAME.<ext> the Label
page writes NAME_mask.png (rail mask, 0/1), NAME_obstacle.png (obstacle mask, 0/1) and NAME.txt
("flag left top right bottom", the box of the obstacle mask, right/bottom exclusive).

Safety rules, in the order a save applies them:

- Confinement: the folder and every file read or replaced resolve (symlinks and ``..`` included)
  inside the data root (`core.io.images.resolve_under`); anything else is refused.
- One writer at a time: a save holds an exclusive `fcntl.flock` on ``.history/NAME.lock`` (loads
  take it shared, so they never see half of a save). The lock dies with its process, so a killed
  save leaves no stale lock. POSIX only.
- Version check: `load` returns the sha256 of the three label files as they were (`SampleVersion`);
  a save whose base version differs from the disk raises `LabelConflict` and writes nothing, so
  two annotators never overwrite each other silently.
- History: the file a save replaces is first hard-linked (copied where links fail) to
  ``.history/NAME_mask.<UTC time>.png`` (likewise ``NAME_obstacle.<time>.png`` and
  ``NAME.<time>.txt``); the newest `HISTORY_DEPTH` per file are kept. Files whose content does
  not change are not rewritten. ``.history`` is a hidden folder, so `list_images` and
  `FolderDataset` never see it, and its names do not end in ``_mask.png``, so dataset pickers do
  not take it for a dataset.
- Atomic files: each file is written to a temp file beside it, fsynced and renamed over the old one
  (`core.io.images.write_bytes`), then the folder is fsynced. A crash leaves every file either old
  or new, never half-written; the three files of one save are not one transaction (a crash between
  them leaves some old and some new, each whole, and the next version check sees it).
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import os
import re
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from core.data.folder import MASK_SUFFIX, OBSTACLE_SUFFIX, bbox, format_label
from core.io.images import (
    IMAGE_SUFFIXES,
    ImageError,
    encode_png,
    list_images,
    read_image,
    read_mask,
    resolve_under,
    write_bytes,
)

HISTORY_DIR = ".history"
HISTORY_DEPTH = 20
LABEL_SUFFIX = ".txt"
# The three label files of one image, in the order they are written and versioned.
LABEL_FILES = (MASK_SUFFIX, OBSTACLE_SUFFIX, LABEL_SUFFIX)
COPY_INFIX = "-copy"
STALE_TEMP_S = 60.0

Status = Literal["none", "rail", "rail+obstacle"]
STATUS_TEXT: dict[str, str] = {
    "none": "no mask",
    "rail": "rail mask",
    "rail+obstacle": "rail mask + obstacles",
}


class LabelConflict(Exception):
    """A save refused because the files changed on disk since they were loaded.

    Attributes:
        name: the image.
        files: the label files whose content differs from the loaded version.
    """

    def __init__(self, name: str, files: list[str]) -> None:
        self.name = name
        self.files = files
        super().__init__(
            f"{name}: {', '.join(files)} changed on disk since you loaded it (someone else saved "
            "this image). Nothing was written. Reload the image to see their labels (your edits "
            "are dropped), or save yours as a copy."
        )


@dataclass(frozen=True, slots=True)
class SampleVersion:
    """What the label files of one image held: (file name, sha256 hex or None when missing)."""

    digests: tuple[tuple[str, str | None], ...]

    def changed(self, other: SampleVersion) -> list[str]:
        """The file names whose digest differs between the two versions, in file order."""
        mine, theirs = dict(self.digests), dict(other.digests)
        names = list(mine) + [name for name in theirs if name not in mine]
        return [name for name in names if mine.get(name) != theirs.get(name)]

    @property
    def is_empty(self) -> bool:
        """True when none of the label files existed."""
        return all(digest is None for _, digest in self.digests)


@dataclass(frozen=True, slots=True)
class LabelEntry:
    """One image of the folder and how far it is labelled.

    Attributes:
        name: the image's stem (NAME).
        image_path: the image file.
        status: "none" (no rail mask), "rail" or "rail+obstacle".
    """

    name: str
    image_path: Path
    status: Status

    @property
    def is_labelled(self) -> bool:
        return self.status != "none"


@dataclass(frozen=True, slots=True)
class LoadedSample:
    """An image with its labels as found on disk.

    Attributes:
        name: the image's stem.
        image: (H, W, 3) uint8 RGB.
        rail_mask: (H, W) uint8 {0, 1}; zeros when there is no NAME_mask.png yet.
        obstacle_mask: (H, W) uint8 {0, 1}; zeros when there is no NAME_obstacle.png.
        has_rail_mask: whether NAME_mask.png existed.
        version: the files' digests at load time; pass it back to `LabelFolder.save`.
    """

    name: str
    image: np.ndarray
    rail_mask: np.ndarray
    obstacle_mask: np.ndarray
    has_rail_mask: bool
    version: SampleVersion


@dataclass(frozen=True, slots=True)
class HistoryEntry:
    """One earlier version of a label file, kept in ``.history``."""

    file_name: str  # the label file it was, e.g. NAME_mask.png
    stamp: str  # UTC time it was replaced, sortable text
    path: Path


def _utc_stamp() -> str:
    now = time.time_ns()
    seconds, nanos = divmod(now, 1_000_000_000)
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime(seconds)) + f".{nanos // 1000:06d}Z"


def _history_name(file_name: str, stamp: str) -> str:
    # NAME_mask.png -> NAME_mask.<stamp>.png; NAME.txt -> NAME.<stamp>.txt
    base, dot, ext = file_name.rpartition(".")
    return f"{base}.{stamp}{dot}{ext}"


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        return None


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # not supported here (e.g. some network file systems): the renames still happened
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class LabelFolder:
    """A folder of images under the data root, opened for labelling.

    Args:
        data_root: the root every path must stay inside.
        folder: the folder, relative to `data_root` or absolute (still inside it).

    Raises:
        ImageError: the folder is outside the data root (also through a symlink), is not a
            folder, or is a ``.history`` folder.
    """

    def __init__(self, data_root: str | os.PathLike, folder: str | os.PathLike) -> None:
        self.data_root = Path(data_root).resolve()
        self.path = resolve_under(self.data_root, folder)
        if HISTORY_DIR in self.path.relative_to(self.data_root).parts:
            raise ImageError(f"{folder}: a label history folder; open the folder above it")
        if not self.path.is_dir():
            raise ImageError(f"{folder}: no such folder under the data root {self.data_root}")

    def __repr__(self) -> str:
        return f"LabelFolder({str(self.path)!r})"

    @property
    def history_dir(self) -> Path:
        return self.path / HISTORY_DIR

    # -----------------------------------------------------------------------------------------
    # Listing

    def _confined(self, path: Path) -> Path:
        return resolve_under(self.data_root, path)

    def image_paths(self) -> dict[str, Path]:
        """The folder's images by name (stem), sorted; images resolving outside the root skipped.

        Raises:
            ImageError: two images share a stem (e.g. a.png and a.jpg).
        """
        paths: dict[str, Path] = {}
        for path in list_images(self.path, exclude_suffixes=(MASK_SUFFIX, OBSTACLE_SUFFIX)):
            try:
                self._confined(path)
            except ImageError:
                continue  # a symlink leaving the data root is not part of the folder
            if path.stem in paths:
                raise ImageError(
                    f"{self.path}: several images are named {path.stem!r} "
                    f"({paths[path.stem].name}, {path.name}); rename one"
                )
            paths[path.stem] = path
        return paths

    def _status(self, name: str) -> Status:
        if not (self.path / f"{name}{MASK_SUFFIX}").is_file():
            return "none"
        label = self.path / f"{name}{LABEL_SUFFIX}"
        try:
            parts = self._confined(label).read_text(encoding="utf-8").split()
            return "rail+obstacle" if parts[:1] == ["1"] else "rail"
        except (OSError, ImageError, UnicodeDecodeError):
            pass
        obstacle = self.path / f"{name}{OBSTACLE_SUFFIX}"
        try:
            return "rail+obstacle" if read_mask(self._confined(obstacle)).any() else "rail"
        except ImageError:
            return "rail"

    def entries(self) -> list[LabelEntry]:
        """Every image with its status, sorted by name."""
        return [LabelEntry(n, p, self._status(n)) for n, p in self.image_paths().items()]

    def progress(self) -> tuple[int, int]:
        """(labelled, total): images with a rail mask, and all images."""
        entries = self.entries()
        return sum(e.is_labelled for e in entries), len(entries)

    def image_path(self, name: str) -> Path:
        """The image file of `name`, which must be one of the listed images.

        Raises:
            ImageError: no such image in the folder (also refuses names with path parts).
        """
        paths = self.image_paths()
        if name not in paths:
            raise ImageError(f"{name!r}: no such image in {self.path}")
        return paths[name]

    def read_image(self, name: str) -> np.ndarray:
        """Decode the image `name` ((H, W, 3) uint8 RGB)."""
        return read_image(self._confined(self.image_path(name)))

    def label_path(self, name: str, suffix: str) -> Path:
        """NAME_mask.png / NAME_obstacle.png / NAME.txt of `name` (confined to the data root)."""
        if suffix not in LABEL_FILES:
            raise ValueError(f"unknown label file suffix {suffix!r}; use one of {LABEL_FILES}")
        return self._confined(self.path / f"{name}{suffix}")

    # -----------------------------------------------------------------------------------------
    # Versions and locks

    def version(self, name: str) -> SampleVersion:
        """The sha256 of `name`'s label files as they are on disk now."""
        return SampleVersion(
            tuple((f"{name}{s}", _sha256(self.label_path(name, s))) for s in LABEL_FILES)
        )

    def _history_dir(self, create: bool) -> Path | None:
        folder = self.history_dir
        if create:
            folder.mkdir(exist_ok=True)
        elif not folder.is_dir():
            return None
        return self._confined(folder)  # a .history symlinked out of the root is refused

    @contextlib.contextmanager
    def _locked(self, name: str, *, exclusive: bool) -> Iterator[None]:
        import fcntl

        try:
            history = self._history_dir(create=exclusive)
        except OSError as err:
            if exclusive:
                raise ImageError(f"{self.path}: cannot write labels here ({err})") from err
            history = None
        if history is None:  # nothing was ever saved here (or a read-only folder): no writer
            yield
            return
        lock_path = history / f"{name}.lock"
        try:
            handle = open(lock_path, "a+b")  # noqa: SIM115 - closed below, after unlocking
        except OSError:
            if exclusive:
                raise
            yield
            return
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
            handle.close()

    # -----------------------------------------------------------------------------------------
    # Load and save

    def load(self, name: str) -> LoadedSample:
        """Read an image and its labels (zeros where a file is missing) with their version.

        Raises:
            ImageError: unknown name, unreadable image or mask, a mask of another size, or a file
                outside the data root.
        """
        image = self.read_image(name)
        shape = image.shape[:2]
        with self._locked(name, exclusive=False):
            masks = []
            for suffix in (MASK_SUFFIX, OBSTACLE_SUFFIX):
                path = self.label_path(name, suffix)
                masks.append(read_mask(path, expected_shape=shape) if path.is_file() else None)
            version = self.version(name)
        rail, obstacle = masks
        zeros = np.zeros(shape, dtype=np.uint8)
        return LoadedSample(
            name=name,
            image=image,
            rail_mask=rail if rail is not None else zeros.copy(),
            obstacle_mask=obstacle if obstacle is not None else zeros.copy(),
            has_rail_mask=rail is not None,
            version=version,
        )

    def _encode(
        self, name: str, rail_mask: np.ndarray, obstacle_mask: np.ndarray
    ) -> dict[str, bytes]:
        from PIL import Image

        rail = np.asarray(rail_mask)
        obstacle = np.asarray(obstacle_mask)
        with Image.open(self._confined(self.image_path(name))) as img:  # header only
            width, height = img.size
        for label, mask in (("rail mask", rail), ("obstacle mask", obstacle)):
            if mask.shape != (height, width):
                raise ValueError(
                    f"{name}: the {label} is {mask.shape[1]}x{mask.shape[0]} but the image is "
                    f"{width}x{height}"
                )
        rail = (rail > 0).astype(np.uint8)
        obstacle = (obstacle > 0).astype(np.uint8)
        box = bbox(obstacle)
        return {
            f"{name}{MASK_SUFFIX}": encode_png(rail),
            f"{name}{OBSTACLE_SUFFIX}": encode_png(obstacle),
            f"{name}{LABEL_SUFFIX}": format_label(box is not None, box).encode("utf-8"),
        }

    def save(
        self,
        name: str,
        rail_mask: np.ndarray,
        obstacle_mask: np.ndarray,
        base: SampleVersion,
    ) -> SampleVersion:
        """Write `name`'s labels if nobody changed them since `base` was loaded.

        The obstacle flag and box of NAME.txt follow the obstacle mask (flag 1 and its bounding
        box when it has pixels, else ``0 0 0 0 0``).

        Args:
            name: the image.
            rail_mask: (H, W) uint8 {0, 1}, the image's size.
            obstacle_mask: (H, W) uint8 {0, 1}.
            base: the version the edits started from (`LoadedSample.version` or the last save's).

        Returns:
            The new version (pass it as `base` to the next save).

        Raises:
            LabelConflict: the files on disk are not those of `base`; nothing was written.
            ImageError / ValueError: unknown name, masks of the wrong size, paths outside the root.
        """
        files = self._encode(name, rail_mask, obstacle_mask)
        with self._locked(name, exclusive=True):
            current = self.version(name)
            changed = current.changed(base)
            if changed:
                raise LabelConflict(name, changed)
            old = dict(current.digests)
            stamp = _utc_stamp()
            written: list[tuple[Path, Path | None]] = []  # (label file, its kept old version)
            try:
                for file_name, data in files.items():
                    if old.get(file_name) == hashlib.sha256(data).hexdigest():
                        continue  # unchanged: no rewrite, no history entry
                    target = self.label_path(name, file_name[len(name) :])
                    kept = self._keep(target, file_name, stamp) if old.get(file_name) else None
                    written.append((target, kept))
                    write_bytes(target, data)
            except BaseException:
                self._roll_back(written)
                raise
            for file_name in files:
                self._prune(file_name)
                self._drop_stale_temp_files(file_name)
            _fsync_dir(self.path)
            _fsync_dir(self.history_dir)
        return SampleVersion(
            tuple((file, hashlib.sha256(data).hexdigest()) for file, data in files.items())
        )

    def save_copy(self, name: str, rail_mask: np.ndarray, obstacle_mask: np.ndarray) -> str:
        """Save the labels under a new image NAME-copyN (the image file copied), after a conflict.

        Returns:
            The new image's name; it appears in `entries` like any other image.
        """
        source = self._confined(self.image_path(name))
        for index in range(1, 10_000):
            new_name = f"{name}{COPY_INFIX}{index}"
            if any(self.path.glob(f"{glob.escape(new_name)}.*")):
                continue
            target = self.path / f"{new_name}{source.suffix}"
            try:
                os.link(source, target)  # fails if it exists: claims the name atomically
            except FileExistsError:
                continue
            except OSError:
                try:
                    with open(target, "xb") as out, open(source, "rb") as src:
                        shutil.copyfileobj(src, out)
                except FileExistsError:
                    continue
            self.save(new_name, rail_mask, obstacle_mask, self.version(new_name))
            return new_name
        raise ImageError(f"{name}: too many copies already")

    # -----------------------------------------------------------------------------------------
    # History

    def _keep(self, target: Path, file_name: str, stamp: str) -> Path:
        kept = self.history_dir / _history_name(file_name, stamp)
        index = 1
        while kept.exists():  # two saves within one microsecond
            kept = self.history_dir / _history_name(file_name, f"{stamp}-{index}")
            index += 1
        try:
            # The rename that follows leaves the old inode to this link alone: no copy needed.
            os.link(target, kept, follow_symlinks=False)
        except OSError:
            shutil.copyfile(target, kept)
        return kept

    def _drop_stale_temp_files(self, file_name: str) -> None:
        # Temp files of writers killed mid-write (dot-named, never listed as images). Only
        # saves holding this image's lock write them, so an old one belongs to a dead writer.
        cutoff = time.time() - STALE_TEMP_S
        for path in self.path.glob(f".{glob.escape(file_name)}.*.tmp"):
            with contextlib.suppress(OSError):
                if path.stat().st_mtime < cutoff:
                    path.unlink()

    def _roll_back(self, written: list[tuple[Path, Path | None]]) -> None:
        """Undo a failed save (an exception, not a kill): put every replaced file back."""
        for target, kept in reversed(written):
            try:
                if kept is None:
                    target.unlink(missing_ok=True)  # did not exist before this save
                else:
                    # The kept link holds the old content: renaming it back restores the file
                    # atomically (and, where the write never happened, just drops the link).
                    os.replace(kept, target)
                    # Where the write never happened both names are links to one file, and a
                    # rename between them does nothing: drop the history name.
                    kept.unlink(missing_ok=True)
            except OSError:
                pass  # best effort; the history still holds what could not be put back

    def history(self, name: str) -> list[HistoryEntry]:
        """The kept earlier versions of `name`'s label files, oldest first."""
        folder = self.history_dir
        if not folder.is_dir():
            return []
        found = []
        for suffix in LABEL_FILES:
            file_name = f"{name}{suffix}"
            pattern = _history_pattern(file_name)
            for path in folder.iterdir():
                match = pattern.match(path.name)
                if match:
                    found.append(HistoryEntry(file_name, match.group(1), path))
        return sorted(found, key=lambda e: (e.stamp, e.file_name))

    def _prune(self, file_name: str) -> None:
        pattern = _history_pattern(file_name)
        kept = sorted(
            (p for p in self.history_dir.iterdir() if pattern.match(p.name)),
            key=lambda p: pattern.match(p.name).group(1),
        )
        for path in kept[: max(0, len(kept) - HISTORY_DEPTH)]:
            path.unlink(missing_ok=True)


def find_image_folders(data_root: str | os.PathLike, depth: int = 2) -> list[str]:
    """Folders under the data root (itself and `depth` levels down) that hold images to label.

    Hidden folders (``.history``, ``.cache``) and symlinks leaving the root are skipped.

    Returns:
        Paths relative to the root, POSIX style, sorted; ``"."`` for the root itself.
    """
    root = Path(data_root).resolve()
    if not root.is_dir():
        return []
    found, level = [], [root]
    for _ in range(depth + 1):
        below = []
        for folder in level:
            try:
                resolve_under(root, folder)
                children = sorted(folder.iterdir())
            except (ImageError, OSError):
                continue
            if any(
                c.suffix.lower() in IMAGE_SUFFIXES
                and not c.name.endswith((MASK_SUFFIX, OBSTACLE_SUFFIX))
                and c.is_file()
                for c in children
            ):
                found.append("." if folder == root else folder.relative_to(root).as_posix())
            below += [c for c in children if c.is_dir() and not c.name.startswith(".")]
        level = below
    return sorted(found)


def _history_pattern(file_name: str) -> re.Pattern[str]:
    base, _, ext = file_name.rpartition(".")
    stamp = r"\d{8}T\d{6}\.\d{6}Z(?:-\d+)?"
    return re.compile(rf"^{re.escape(base)}\.({stamp})\.{re.escape(ext)}$")
