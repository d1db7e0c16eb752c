import io

import numpy as np
import pytest
from PIL import Image

from core.io.images import (
    ImageError,
    list_images,
    read_image,
    read_label,
    read_mask,
    resolve_under,
    write_npy,
    write_png,
)


def _png_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def test_read_image_converts_grey_and_rgba_to_rgb(tmp_path):
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    rgba = np.zeros((3, 4, 4), dtype=np.uint8)
    rgba[..., 0] = 200
    assert read_image(_png_bytes(grey)).shape == (3, 4, 3)
    out = read_image(_png_bytes(rgba))
    assert out.shape == (3, 4, 3) and out.dtype == np.uint8 and (out[..., 0] == 200).all()


def test_read_image_refuses_garbage_with_a_clear_message(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"this is not a png")
    with pytest.raises(ImageError, match="not a readable image"):
        read_image(bad)
    with pytest.raises(ImageError, match="no such file"):
        read_image(tmp_path / "missing.png")


def test_read_mask_accepts_0_1_and_0_255_and_checks_the_size():
    m01 = np.array([[0, 1], [1, 0]], dtype=np.uint8)
    assert (read_mask(_png_bytes(m01)) == m01).all()
    assert (read_mask(_png_bytes(m01 * 255)) == m01).all()
    with pytest.raises(ImageError, match="exactly the image's size"):
        read_mask(_png_bytes(m01), expected_shape=(3, 2))


def test_read_label_keeps_values():
    lab = np.array([[0, 1, 2]], dtype=np.uint8)
    assert (read_label(_png_bytes(lab)) == lab).all()


def test_atomic_writers_leave_no_temp_files(tmp_path):
    write_png(tmp_path / "a.png", np.zeros((2, 2), np.uint8))
    write_npy(tmp_path / "a.npy", np.ones((2, 2), np.float32))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npy", "a.png"]
    assert np.load(tmp_path / "a.npy").dtype == np.float32


def test_list_images_skips_masks(tmp_path):
    for name in ("b.png", "a.jpg", "a_mask.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in list_images(tmp_path, ("_mask.png",))] == ["a.jpg", "b.png"]


def test_resolve_under_refuses_escapes(tmp_path):
    (tmp_path / "sets").mkdir()
    assert resolve_under(tmp_path, "sets") == (tmp_path / "sets").resolve()
    with pytest.raises(ImageError, match="outside the data root"):
        resolve_under(tmp_path / "sets", "../")
    with pytest.raises(ImageError, match="outside the data root"):
        resolve_under(tmp_path / "sets", "/etc")


def test_atomic_writes_get_ordinary_permissions(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        path = write_png(tmp_path / "p.png", np.zeros((2, 2), np.uint8))
    finally:
        os.umask(mask)
    assert oct(path.stat().st_mode & 0o777) == oct(0o644)


def test_read_mask_file_names_the_file_it_refuses(tmp_path):
    from core.io.images import read_mask_file

    path = tmp_path / "frame_mask.png"
    write_png(path, np.ones((4, 6), np.uint8))
    assert read_mask_file(path, (4, 6)).shape == (4, 6)
    with pytest.raises(ImageError, match=r"frame_mask.png: mask is 6x4 but the image is 5x4"):
        read_mask_file(path, (4, 5))
