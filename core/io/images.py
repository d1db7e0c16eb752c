"""Safe reading and atomic writing of images, masks and score maps.

Every reader here returns plain numpy arrays with a fixed convention and raises `ImageError`
(a `ValueError`) with a message a user can act on; nothing here prints a traceback at a user.

Conventions:
    image: (H, W, 3) uint8 RGB.
    mask:  (H, W) uint8 with values {0, 1}; files may hold 0/1 or 0/255.
    label: (H, W) uint8 with values {0, 1, 2} (0 background, 1 rail, 2 obstacle), FishyRails style.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff")
# Decompression-bomb guard: a 100 MP frame is far beyond any rail camera; refuse before decoding.
MAX_PIXELS = 100_000_000


class ImageError(ValueError):
    """An image, mask or score file that cannot be used, with the reason."""


def _open(source: str | os.PathLike | bytes | io.BytesIO) -> Image.Image:
    name = source if isinstance(source, (str, os.PathLike)) else "uploaded data"
    try:
        if isinstance(source, bytes):
            source = io.BytesIO(source)
        img = Image.open(source)
        if img.width * img.height > MAX_PIXELS:
            raise ImageError(
                f"{name}: {img.width}x{img.height} is too large "
                f"(limit {MAX_PIXELS // 1_000_000} megapixels)"
            )
        img.load()
    except ImageError:
        raise
    except FileNotFoundError as err:
        raise ImageError(f"{name}: no such file") from err
    except (UnidentifiedImageError, OSError, SyntaxError, Image.DecompressionBombError) as err:
        raise ImageError(f"{name}: not a readable image ({err.__class__.__name__}: {err})") from err
    return img


def read_image(source: str | os.PathLike | bytes | io.BytesIO) -> np.ndarray:
    """Decode any PIL-readable image to RGB.

    Grey, palette, 16-bit and RGBA inputs are converted (alpha is dropped, EXIF rotation applied).

    Returns:
        (H, W, 3) uint8 RGB.

    Raises:
        ImageError: the file is missing, corrupt, not an image, or larger than `MAX_PIXELS`.
    """
    from PIL import ImageOps

    img = _open(source)
    try:
        img = ImageOps.exif_transpose(img)
    except Exception:  # noqa: BLE001 - a broken EXIF block must not lose the pixels
        pass
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, dtype=np.float64)
        arr = (255.0 * arr / max(float(arr.max()), 1.0)).astype(np.uint8)
        return np.repeat(arr[..., None], 3, axis=2)
    return np.ascontiguousarray(np.asarray(img.convert("RGB"), dtype=np.uint8))


def read_rgba(source: str | os.PathLike | bytes | io.BytesIO) -> np.ndarray:
    """Decode an image keeping its alpha channel (opaque if it has none).

    Returns:
        (H, W, 4) uint8 RGBA.
    """
    return np.ascontiguousarray(np.asarray(_open(source).convert("RGBA"), dtype=np.uint8))


def read_mask(
    source: str | os.PathLike | bytes | io.BytesIO,
    expected_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """Read a binary mask stored as 0/1 or 0/255 (any other non-zero value counts as 1).

    Colour masks are reduced to "any channel non-zero". With `expected_shape` = (H, W) a mask of
    another size is refused rather than silently resized.

    Returns:
        (H, W) uint8 in {0, 1}.

    Raises:
        ImageError: unreadable, or not of `expected_shape`.
    """
    img = _open(source)
    arr = np.asarray(img.convert("RGBA") if img.mode in ("P", "PA") else img)
    if arr.ndim == 3:
        arr = arr[..., :3].max(axis=2) if arr.shape[2] >= 3 else arr[..., 0]
    mask = (arr > 0).astype(np.uint8)
    if expected_shape is not None and mask.shape != tuple(expected_shape):
        h, w = expected_shape
        raise ImageError(
            f"mask is {mask.shape[1]}x{mask.shape[0]} but the image is {w}x{h}; "
            "a rail mask must have exactly the image's size"
        )
    return mask


def read_mask_file(path: str | os.PathLike, expected_shape: tuple[int, int]) -> np.ndarray:
    """`read_mask` of a file beside an image, with the file named in any error.

    Raises:
        ImageError: unreadable, or not of `expected_shape` (the message starts with the path).
    """
    try:
        return read_mask(path, expected_shape=expected_shape)
    except ImageError as err:
        raise ImageError(f"{path}: {err}") from err


def read_label(source: str | os.PathLike | bytes | io.BytesIO) -> np.ndarray:
    """Read a label map keeping its integer values (e.g. FishyRails 0/1/2, RailSem19 ids).

    Returns:
        (H, W) uint8.
    """
    img = _open(source)
    arr = np.asarray(img)
    if arr.ndim == 3:
        arr = arr[..., 0]
    return np.ascontiguousarray(arr.astype(np.uint8))


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write bytes atomically (temp file beside the target, fsync, rename). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Write beside the target and rename: a crash leaves the old file or the new one, never half.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp creates 0600 files; give the result the permissions a plain open() would.
        os.chmod(tmp, 0o666 & ~_current_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def encode_png(array: np.ndarray) -> bytes:
    """Encode a (H, W) or (H, W, 3|4) uint8 array as PNG bytes (deterministic, no metadata)."""
    if array.dtype != np.uint8:
        raise ImageError(f"PNG data must be uint8, got {array.dtype}")
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def write_png(path: str | os.PathLike, array: np.ndarray) -> Path:
    """Write a uint8 image or mask as PNG atomically (temp file + rename). Returns the path."""
    path = Path(path)
    write_bytes(path, encode_png(array))
    return path


def write_jpeg(path: str | os.PathLike, image: np.ndarray, quality: int = 92) -> Path:
    """Write a (H, W, 3) uint8 RGB image as JPEG atomically. Returns the path."""
    path = Path(path)
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=int(quality))
    write_bytes(path, buf.getvalue())
    return path


def write_npy(path: str | os.PathLike, array: np.ndarray) -> Path:
    """Write a numpy array (e.g. a float32 score map) atomically as .npy. Returns the path."""
    path = Path(path)
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    write_bytes(path, buf.getvalue())
    return path


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 text atomically. Returns the path."""
    path = Path(path)
    write_bytes(path, text.encode("utf-8"))
    return path


def list_images(folder: str | os.PathLike, exclude_suffixes: tuple[str, ...] = ()) -> list[Path]:
    """List the image files directly inside `folder`, sorted by name.

    Names ending in any of `exclude_suffixes` (e.g. ``("_mask.png", "_obstacle.png")``) are skipped.

    Raises:
        ImageError: `folder` does not exist or is not a folder.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ImageError(f"{folder}: not a folder")
    return sorted(
        p
        for p in folder.iterdir()
        if p.is_file()
        and p.suffix.lower() in IMAGE_SUFFIXES
        and not any(p.name.endswith(s) for s in exclude_suffixes)
    )


def read_named_source(
    source: str | os.PathLike | bytes, name: str | None, what: str
) -> tuple[bytes, str]:
    """The bytes of a path or an upload, and the file name whose suffix tells their format.

    Args:
        source: a path, or the file's bytes (an upload).
        name: the file name (required with bytes; default: the path's own name).
        what: what the file is, for messages ("calibration", "track map").

    Raises:
        FileNotFoundError: no such file.
        ValueError: bytes without a name.
    """
    if isinstance(source, bytes | bytearray):
        if name is None:
            raise ValueError(f"{what} bytes need a file name to tell the format")
        return bytes(source), name
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"no {what} file {path}")
    return path.read_bytes(), name or path.name


def resolve_under(root: str | os.PathLike, candidate: str | os.PathLike) -> Path:
    """Resolve `candidate` (relative to `root`, or absolute) and refuse anything outside `root`.

    Symbolic links and ``..`` are resolved first, so neither can escape the data root.

    Raises:
        ImageError: the resolved path is not inside `root`.
    """
    root_path = Path(root).resolve()
    path = Path(candidate)
    path = (path if path.is_absolute() else root_path / path).resolve()
    if path != root_path and root_path not in path.parents:
        raise ImageError(f"{candidate}: outside the data root {root_path}; refusing to read it")
    return path
