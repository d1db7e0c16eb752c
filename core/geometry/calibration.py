"""Read a `Camera` from a calibration file, write one as TOML, and a few named presets.

Formats (picked by the file name's suffix):
    .yaml / .yml / .xml / .json written by ``cv2.FileStorage`` (OpenCV's calibration sample and
        most calibration tools): ``camera_matrix`` (or ``K``), ``distortion_coefficients`` (or
        ``D``), ``image_width`` and ``image_height``; optional scalars ``height_m``,
        ``pitch_deg``, ``yaw_deg`` and ``roll_deg`` for the mounting. Read with cv2.FileStorage.
    .json without those OpenCV keys: plain JSON, either `Camera.to_json()`'s flat fields or the
        TOML layout below as two objects.
    .toml::

        [intrinsics]                 # width, height, fx, fy required; cx, cy default to the centre
        width = 1920
        height = 1080
        fx = 1900.0
        fy = 1900.0
        cx = 959.5
        cy = 539.5
        k1 = 0.0                     # radial distortion, OpenCV convention
        k2 = 0.0
        [extrinsics]                 # optional; defaults are Camera's
        height_m = 2.6               # above the rail top
        pitch_deg = 4.0              # positive looks down
        yaw_deg = 0.0                # positive looks right
        roll_deg = 0.0

Distortion: `Camera` models radial k1, k2 only. OpenCV's other terms (tangential p1, p2, k3, the
rational k4..k6, thin prism s1..s4, tilt tx, ty) and a skewed camera matrix are ignored. Where
ignoring them moves some pixel of the frame by more than `IGNORED_TOLERANCE_PX`, reading fails
with a ValueError that says by how much (or only warns with ``allow_ignored=True``).

Files are parsed as data only (tomllib, json, cv2.FileStorage); nothing is evaluated or unpickled.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from core.geometry.camera import Camera
from core.io.images import read_named_source

# Ignored distortion terms may move a frame pixel by at most this much before reading refuses.
IGNORED_TOLERANCE_PX = 1.0

OPENCV_SUFFIXES = (".yaml", ".yml", ".xml")
SUFFIXES = (".toml", ".json", *OPENCV_SUFFIXES)

_INTRINSICS = ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2")
_REQUIRED_INTRINSICS = ("width", "height", "fx", "fy")
_EXTRINSICS = ("height_m", "pitch_deg", "yaw_deg", "roll_deg")

PRESETS: dict[str, Camera] = {
    # The embedded world's default camera (core.world.scene draws around it).
    "world-1920x1080": Camera(),
    # A tram's windscreen camera: wider lens, lower, looking down a little more.
    "tram-1280x720": Camera(
        width=1280, height=720, fx=1000.0, fy=1000.0, height_m=2.0, pitch_deg=6.0
    ),
    # A driver's-eye cab camera of a main-line train, 2.2 m above the rail top.
    "cab-2.2m-1920x1080": Camera(height_m=2.2, fx=2200.0, fy=2200.0, pitch_deg=3.0),
}


def read_camera(
    source: str | os.PathLike | bytes, *, name: str | None = None, allow_ignored: bool = False
) -> Camera:
    """Read a camera from a calibration file (formats in the module docstring).

    Args:
        source: a path, or the file's bytes (an upload); bytes need `name` for the format.
        name: file name whose suffix selects the format (default: the path's own name).
        allow_ignored: warn instead of failing when distortion terms `Camera` cannot model would
            move pixels by more than `IGNORED_TOLERANCE_PX`.

    Returns:
        The camera; extrinsics the file does not give keep `Camera`'s defaults.

    Raises:
        FileNotFoundError: no such file.
        ValueError: unknown format, unreadable file, missing keys or bad values; the message names
            the file and the key.
    """
    data, name = read_named_source(source, name, "calibration")
    suffix = Path(name).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"{name}: unknown calibration format {suffix or '(no suffix)'!r}; use one of "
            f"{', '.join(SUFFIXES)}"
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{name}: not a UTF-8 text file ({err.reason})") from None
    try:
        if suffix == ".toml":
            return _from_toml(text)
        if suffix in OPENCV_SUFFIXES:
            return _from_opencv(text, allow_ignored)
        try:
            record = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"not valid JSON ({err})") from None
        if isinstance(record, dict) and _opencv_keys(record):
            return _from_opencv(text, allow_ignored)
        return camera_from_record(record)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None


def camera_from_record(record: Any) -> Camera:
    """A camera from plain data: `Camera.to_json()`'s flat keys, or {intrinsics, extrinsics}.

    Raises:
        ValueError: not an object, unknown or missing keys, values that are not numbers.
    """
    if not isinstance(record, dict):
        raise ValueError(f"expected an object of camera fields, got {type(record).__name__}")
    if "intrinsics" in record or "extrinsics" in record:
        unknown = set(record) - {"intrinsics", "extrinsics"}
        if unknown:
            raise ValueError(f"unknown tables {sorted(unknown)}; allowed: intrinsics, extrinsics")
        intrinsics = _table(record, "intrinsics", _INTRINSICS, required=True)
        extrinsics = _table(record, "extrinsics", _EXTRINSICS, required=False)
        values = {**intrinsics, **extrinsics}
    else:
        names = tuple(f.name for f in fields(Camera))
        unknown = set(record) - set(names)
        if unknown:
            raise ValueError(f"unknown camera keys {sorted(unknown)}; allowed: {list(names)}")
        values = {
            key: _number(key, value, key) for key, value in record.items() if value is not None
        }
    missing = [key for key in _REQUIRED_INTRINSICS if key not in values]
    if missing:
        raise ValueError(f"missing intrinsics {missing} (needed: {list(_REQUIRED_INTRINSICS)})")
    return _camera(values)


def camera_to_toml(camera: Camera) -> str:
    """The camera as TOML text in the layout `read_camera` reads back (cx, cy always written)."""
    cx, cy = camera.principal_point
    intrinsics = {
        "width": camera.width,
        "height": camera.height,
        "fx": camera.fx,
        "fy": camera.fy,
        "cx": cx,
        "cy": cy,
        "k1": camera.k1,
        "k2": camera.k2,
    }
    extrinsics = {key: getattr(camera, key) for key in _EXTRINSICS}
    lines = ["# RailSight camera (core.geometry.calibration)", "[intrinsics]"]
    lines += [f"{key} = {_toml_number(value)}" for key, value in intrinsics.items()]
    lines += ["", "[extrinsics]"]
    lines += [f"{key} = {_toml_number(value)}" for key, value in extrinsics.items()]
    return "\n".join(lines) + "\n"


def write_camera_toml(path: str | os.PathLike, camera: Camera) -> Path:
    """Write `camera_to_toml(camera)` atomically. Returns the path."""
    from core.io.images import write_text

    return write_text(path, camera_to_toml(camera))


def preset(name: str) -> Camera:
    """The preset camera `name` (a key of `PRESETS`)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown camera preset {name!r}; presets: {', '.join(PRESETS)}") from None


def ignored_distortion_px(
    camera_matrix: np.ndarray, distortion: np.ndarray, size: tuple[int, int]
) -> float:
    """Largest shift (px) over the frame from modelling only fx, fy, cx, cy, k1, k2.

    Compares OpenCV's full model (`cv2.projectPoints` with every coefficient and the skew)
    against the reduced one on a grid of pixels of the frame (borders included).

    Args:
        camera_matrix: (3, 3) K.
        distortion: OpenCV coefficients (4, 5, 8, 12 or 14 of them).
        size: (width, height) of the frame in px.
    """
    import cv2

    width, height = size
    k = np.asarray(camera_matrix, np.float64)
    coeffs = np.asarray(distortion, np.float64).ravel()
    reduced = np.zeros_like(coeffs)
    reduced[:2] = coeffs[:2]
    if not coeffs[2:].any() and abs(k[0, 1]) < 1e-12:
        return 0.0
    # Rays through a grid of the frame under the reduced model, projected by both models.
    u, v = np.meshgrid(np.linspace(0, width - 1, 17), np.linspace(0, height - 1, 17))
    reduced_camera = Camera(
        width=width,
        height=height,
        fx=k[0, 0],
        fy=k[1, 1],
        cx=k[0, 2],
        cy=k[1, 2],
        k1=coeffs[0],
        k2=coeffs[1],
    )
    x, y = reduced_camera.undistort((u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1])
    points = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)
    zero = np.zeros(3)
    full, _ = cv2.projectPoints(points, zero, zero, k, coeffs)
    k_plain = k.copy()
    k_plain[0, 1] = 0.0
    plain, _ = cv2.projectPoints(points, zero, zero, k_plain, reduced)
    shift = np.linalg.norm(full.reshape(-1, 2) - plain.reshape(-1, 2), axis=1)
    return float(np.nanmax(shift)) if np.isfinite(shift).any() else math.inf


# ---- readers ------------------------------------------------------------------------------------


def _from_toml(text: str) -> Camera:
    try:
        record = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"not valid TOML ({err})") from None
    if "intrinsics" not in record:
        raise ValueError("missing the [intrinsics] table (width, height, fx, fy, ...)")
    return camera_from_record(record)


def _opencv_keys(record: dict) -> bool:
    return any(key in record for key in ("camera_matrix", "K"))


def _from_opencv(text: str, allow_ignored: bool) -> Camera:
    import cv2

    try:
        storage = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as err:
        detail = str(err.__cause__ or err).strip()
        # Keep OpenCV's reason, not its build paths: "...: error: (-212:Parsing error) <reason>".
        detail = detail.rsplit("error)", 1)[-1].strip() if "error)" in detail else detail[-160:]
        raise ValueError(f"cv2.FileStorage cannot parse it: {detail}") from None
    try:
        if not storage.isOpened():
            raise ValueError("cv2.FileStorage cannot open it")
        matrix = _opencv_matrix(storage, ("camera_matrix", "K"), required=True)
        if matrix.shape != (3, 3):
            raise ValueError(f"camera_matrix must be 3x3, got {matrix.shape[0]}x{matrix.shape[1]}")
        if not np.isfinite(matrix).all():
            raise ValueError("camera_matrix holds NaN or inf")
        if not np.allclose(matrix[2], [0.0, 0.0, 1.0]) or matrix[1, 0] != 0.0:
            raise ValueError(
                f"camera_matrix must look like [[fx s cx] [0 fy cy] [0 0 1]], got {matrix.tolist()}"
            )
        distortion = _opencv_matrix(storage, ("distortion_coefficients", "D"), required=False)
        coeffs = np.zeros(5) if distortion is None else distortion.ravel()
        if len(coeffs) not in (4, 5, 8, 12, 14):
            raise ValueError(
                f"distortion_coefficients must have 4, 5, 8, 12 or 14 values, got {len(coeffs)}"
            )
        if not np.isfinite(coeffs).all():
            raise ValueError("distortion_coefficients hold NaN or inf")
        width = _opencv_scalar(storage, ("image_width", "width"), required=True)
        height = _opencv_scalar(storage, ("image_height", "height"), required=True)
        mounting = {
            key: value
            for key in _EXTRINSICS
            if (value := _opencv_scalar(storage, (key,), required=False)) is not None
        }
    finally:
        storage.release()
    size = (_integer("image_width", width), _integer("image_height", height))
    shift = ignored_distortion_px(matrix, coeffs, size)
    if shift > IGNORED_TOLERANCE_PX:
        message = (
            f"the tangential / k3 / rational / prism terms or the skew, which RailSight ignores "
            f"(it models k1, k2 only), move pixels by up to {shift:.1f} px "
            f"(tolerance {IGNORED_TOLERANCE_PX} px): recalibrate with k1, k2 only "
            f"(cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3) or undistort the images first"
        )
        if not allow_ignored:
            raise ValueError(message)
        warnings.warn(message, stacklevel=3)
    values = {
        "width": size[0],
        "height": size[1],
        "fx": float(matrix[0, 0]),
        "fy": float(matrix[1, 1]),
        "cx": float(matrix[0, 2]),
        "cy": float(matrix[1, 2]),
        "k1": float(coeffs[0]),
        "k2": float(coeffs[1]),
        **mounting,
    }
    return _camera(values)


def _opencv_node(storage, names: tuple[str, ...]):
    for name in names:
        node = storage.getNode(name)
        if not node.empty():
            return name, node
    return None, None


def _opencv_matrix(storage, names: tuple[str, ...], *, required: bool) -> np.ndarray | None:
    name, node = _opencv_node(storage, names)
    if node is None:
        if required:
            raise ValueError(f"missing {' / '.join(names)} (the 3x3 camera matrix)")
        return None
    matrix = node.mat()
    if matrix is None:
        raise ValueError(f"{name} is not an OpenCV matrix (type_id opencv-matrix)")
    return np.asarray(matrix, np.float64).reshape(matrix.shape[0], -1)


def _opencv_scalar(storage, names: tuple[str, ...], *, required: bool) -> float | None:
    name, node = _opencv_node(storage, names)
    if node is None:
        if required:
            raise ValueError(f"missing {' / '.join(names)} (the frame size the calibration is for)")
        return None
    if not (node.isInt() or node.isReal()):
        raise ValueError(f"{name} must be a number")
    return float(node.real())


# ---- values -------------------------------------------------------------------------------------


def _table(record: dict, table: str, allowed: tuple[str, ...], *, required: bool) -> dict:
    values = record.get(table)
    if values is None:
        if required:
            raise ValueError(f"missing the {table} table")
        return {}
    if not isinstance(values, dict):
        raise ValueError(f"{table} must be a table of numbers, got {type(values).__name__}")
    unknown = set(values) - set(allowed)
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)} in {table}; allowed: {list(allowed)}")
    return {key: _number(f"{table}.{key}", value, key) for key, value in values.items()}


def _number(where: str, value: Any, key: str) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{where} must be finite, got {value!r}")
    if key in ("width", "height"):
        return _integer(where, value)
    return float(value)


def _integer(where: str, value: float) -> int:
    if value != int(value) or value < 1:
        raise ValueError(f"{where} must be a positive whole number of pixels, got {value!r}")
    return int(value)


def _camera(values: dict[str, Any]) -> Camera:
    try:
        return replace(Camera(), **values)
    except ValueError as err:  # Camera's own range checks
        raise ValueError(f"bad camera: {err}") from None


def _toml_number(value: float | int) -> str:
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return repr(float(value))
