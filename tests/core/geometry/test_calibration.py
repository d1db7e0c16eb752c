import json
from dataclasses import replace

import numpy as np
import pytest

from core.geometry.calibration import (
    PRESETS,
    camera_from_record,
    camera_to_toml,
    ignored_distortion_px,
    preset,
    read_camera,
    write_camera_toml,
)
from core.geometry.camera import Camera

K = np.array([[1000.0, 0.0, 641.5], [0.0, 1002.0, 358.25], [0.0, 0.0, 1.0]])


def write_opencv(
    path,
    *,
    matrix=K,
    distortion=(-0.1, 0.02, 0.0, 0.0, 0.0),
    size=(1280, 720),
    extra=None,
    matrix_key="camera_matrix",
    distortion_key="distortion_coefficients",
):
    import cv2

    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if size is not None:
        storage.write("image_width", size[0])
        storage.write("image_height", size[1])
    if matrix is not None:
        storage.write(matrix_key, np.asarray(matrix, np.float64))
    if distortion is not None:
        storage.write(distortion_key, np.asarray(distortion, np.float64).reshape(1, -1))
    for key, value in (extra or {}).items():
        storage.write(key, value)
    storage.release()
    return path


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".xml", ".json"])
def test_opencv_files_written_by_filestorage(tmp_path, suffix):
    camera = read_camera(write_opencv(tmp_path / f"cam{suffix}"))
    assert (camera.width, camera.height) == (1280, 720)
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (1000.0, 1002.0, 641.5, 358.25)
    assert (camera.k1, camera.k2) == pytest.approx((-0.1, 0.02))
    assert camera.height_m == Camera().height_m  # mounting not in the file: defaults


def test_opencv_short_keys_mounting_and_uploaded_bytes(tmp_path):
    path = write_opencv(
        tmp_path / "cam.yaml",
        matrix_key="K",
        distortion_key="D",
        distortion=(-0.05, 0.0, 0.0, 0.0),
        extra={"height_m": 2.2, "pitch_deg": 3.5},
    )
    camera = read_camera(path.read_bytes(), name="upload.yaml")
    assert camera.k1 == pytest.approx(-0.05) and camera.height_m == 2.2
    assert camera.pitch_deg == 3.5


def test_large_ignored_terms_fail_with_their_size_or_warn(tmp_path):
    path = write_opencv(tmp_path / "cam.yaml", distortion=(-0.1, 0.02, 0.003, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"cam.yaml: .*tangential.* \d+\.\d px"):
        read_camera(path)
    with pytest.warns(UserWarning, match="k1, k2 only"):
        camera = read_camera(path, allow_ignored=True)
    assert camera.k1 == pytest.approx(-0.1)
    # Tiny tangential terms (far below a pixel) pass silently.
    small = write_opencv(tmp_path / "small.yaml", distortion=(-0.1, 0.02, 1e-6, -1e-6, 0.0))
    assert read_camera(small).k2 == pytest.approx(0.02)
    assert ignored_distortion_px(K, np.array([0.1, 0.0, 0.0, 0.0]), (1280, 720)) == 0.0
    assert ignored_distortion_px(K, np.array([0.0, 0.0, 0.0, 0.0, 0.05]), (1280, 720)) > 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"matrix": None}, "missing camera_matrix / K"),
        ({"size": None}, "missing image_width"),
        ({"matrix": np.eye(2)}, "must be 3x3"),
        ({"distortion": (0.1, 0.2, 0.0)}, "4, 5, 8, 12 or 14"),
        ({"matrix": [[-5.0, 0, 640], [0, 1000, 360], [0, 0, 1]]}, "bad camera: focal"),
    ],
)
def test_opencv_errors_name_the_problem(tmp_path, kwargs, message):
    path = write_opencv(tmp_path / "cam.yaml", **kwargs)
    with pytest.raises(ValueError, match=message):
        read_camera(path)


def test_plain_json_both_layouts():
    camera = Camera(width=640, height=360, fx=500.0, fy=501.0, k1=-0.02, height_m=3.1, yaw_deg=1.0)
    flat = json.dumps(camera.to_json()).encode()
    assert read_camera(flat, name="cam.json") == camera
    nested = {
        "intrinsics": {"width": 640, "height": 360, "fx": 500.0, "fy": 501.0, "k1": -0.02},
        "extrinsics": {"height_m": 3.1, "yaw_deg": 1.0},
    }
    assert read_camera(json.dumps(nested).encode(), name="cam.json") == camera


def test_toml_round_trip(tmp_path):
    for camera in (
        *PRESETS.values(),
        Camera(cx=900.0, cy=500.0, k1=-0.07, k2=0.003, roll_deg=-1.5),
    ):
        path = write_camera_toml(tmp_path / "cam.toml", camera)
        again = read_camera(path)
        assert again.principal_point == camera.principal_point
        # The file spells out a default (centred) principal point; all else is the same.
        assert replace(again, cx=None, cy=None) == replace(camera, cx=None, cy=None)
    assert "[intrinsics]" in camera_to_toml(Camera()) and "[extrinsics]" in camera_to_toml(Camera())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[intrinsics]\nwidth = 640\nheight = 360\nfx = 500.0\n", r"missing intrinsics \['fy'\]"),
        ('[intrinsics]\nwidth = 640\nheight = 360\nfx = "wide"\nfy = 1.0\n', "fx must be a number"),
        ("[intrinsics]\nwidth = 640.5\nheight = 360\nfx = 5.0\nfy = 5.0\n", "whole number"),
        ("[intrinsics]\nwidth = 640\nheight = 360\nfx = 5.0\nfy = 5.0\nf = 1\n", "unknown keys"),
        ("[extrinsics]\nheight_m = 2.0\n", r"missing the \[intrinsics\] table"),
        ("[intrinsics\nwidth = 1", "not valid TOML"),
        (
            "[intrinsics]\nwidth = 64\nheight = 36\nfx = 5.0\nfy = 5.0\n[extrinsics]\n"
            "pitch_deg = 95.0\n",
            "pitch_deg must lie",
        ),
    ],
)
def test_toml_errors_name_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        read_camera(text.encode(), name="cam.toml")


def test_unknown_format_missing_file_and_bad_records(tmp_path):
    with pytest.raises(ValueError, match="unknown calibration format '.ini'"):
        read_camera(b"fx=1", name="cam.ini")
    with pytest.raises(ValueError, match="need a file name"):
        read_camera(b"{}")
    with pytest.raises(FileNotFoundError):
        read_camera(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_camera(b"{", name="cam.json")
    with pytest.raises(ValueError, match="unknown camera keys"):
        camera_from_record({"width": 10, "height": 10, "fx": 1.0, "fy": 1.0, "focal": 3})
    with pytest.raises(ValueError, match="cannot parse"):
        read_camera(b"camera_matrix: [", name="cam.yaml")


def test_presets():
    assert {"world-1920x1080", "tram-1280x720", "cab-2.2m-1920x1080"} <= set(PRESETS)
    assert preset("world-1920x1080") == Camera()
    assert (PRESETS["tram-1280x720"].width, PRESETS["tram-1280x720"].height) == (1280, 720)
    assert PRESETS["cab-2.2m-1920x1080"].height_m == 2.2
    with pytest.raises(KeyError, match="presets: world-1920x1080"):
        preset("nope")
