"""LabelFolder: listing and status, confinement, versioned saves, history, crash and race safety."""

from __future__ import annotations

import os
import random
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from core.data.folder import FolderDataset
from core.io.images import ImageError, list_images, read_mask, write_png
from core.label.store import HISTORY_DIR, LabelConflict, LabelFolder


def _image(seed: int = 0, shape: tuple[int, int] = (12, 16)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, size=(*shape, 3), dtype=np.uint8)


def _mask(value_box: tuple[int, int, int, int], shape: tuple[int, int] = (12, 16)) -> np.ndarray:
    left, top, right, bottom = value_box
    mask = np.zeros(shape, np.uint8)
    mask[top:bottom, left:right] = 1
    return mask


@pytest.fixture
def root(tmp_path: Path) -> Path:
    """A data root with folder `set`: a (no labels), b (rail), c (rail + obstacle)."""
    data = tmp_path / "data"
    folder = data / "set"
    folder.mkdir(parents=True)
    for index, name in enumerate("abc"):
        write_png(folder / f"{name}.png", _image(index))
    write_png(folder / "b_mask.png", _mask((4, 0, 10, 12)))
    (folder / "b.txt").write_text("0 0 0 0 0\n")
    write_png(folder / "c_mask.png", _mask((4, 0, 10, 12)) * 255)  # 0/255 is read too
    write_png(folder / "c_obstacle.png", _mask((5, 5, 8, 9)))
    (folder / "c.txt").write_text("1 5 5 8 9\n")
    return data


def test_entries_status_and_progress(root):
    folder = LabelFolder(root, "set")
    assert [(e.name, e.status) for e in folder.entries()] == [
        ("a", "none"),
        ("b", "rail"),
        ("c", "rail+obstacle"),
    ]
    assert folder.progress() == (2, 3)


def test_load_missing_labels_are_zeros_and_versions_differ_by_content(root):
    folder = LabelFolder(root, "set")
    a = folder.load("a")
    assert a.image.shape == (12, 16, 3) and not a.has_rail_mask
    assert not a.rail_mask.any() and not a.obstacle_mask.any()
    assert a.version.is_empty
    c = folder.load("c")
    assert c.has_rail_mask and c.rail_mask.max() == 1 and c.obstacle_mask.sum() == 12
    assert not c.version.is_empty


def test_save_writes_the_folder_format(root):
    folder = LabelFolder(root, "set")
    loaded = folder.load("a")
    rail, obstacle = _mask((2, 0, 6, 12)), _mask((3, 4, 5, 7))
    version = folder.save("a", rail, obstacle, loaded.version)
    path = folder.path
    assert read_mask(path / "a_mask.png").tolist() == rail.tolist()
    from PIL import Image

    assert set(np.unique(np.asarray(Image.open(path / "a_mask.png")))) == {0, 1}  # stored 0/1
    assert read_mask(path / "a_obstacle.png").tolist() == obstacle.tolist()
    assert (path / "a.txt").read_text() == "1 3 4 5 7\n"
    assert version == folder.version("a")
    # What the rest of RailSight reads: FolderDataset sees the sample, and nothing else.
    sample = FolderDataset(path)[0]
    assert sample.name == "a" and sample.has_obstacle and sample.box == (3, 4, 5, 7)
    # No obstacle: flag 0 and an all-zero box.
    folder.save("a", rail, np.zeros_like(rail), version)
    assert (path / "a.txt").read_text() == "0 0 0 0 0\n"
    assert folder.progress() == (3, 3)


def test_save_keeps_the_previous_version_in_history(root):
    folder = LabelFolder(root, "set")
    loaded = folder.load("b")
    old = loaded.rail_mask.copy()
    folder.save("b", _mask((0, 0, 3, 12)), loaded.obstacle_mask, loaded.version)
    kept = [e for e in folder.history("b") if e.file_name == "b_mask.png"]
    assert len(kept) == 1 and read_mask(kept[0].path).tolist() == old.tolist()
    # b had no obstacle file: nothing to keep; b.txt did not change: not rewritten, not kept.
    assert {e.file_name for e in folder.history("b")} == {"b_mask.png"}
    # The history neither shows as images nor confuses the dataset readers.
    assert [e.name for e in folder.entries()] == ["a", "b", "c"]
    assert [p.name for p in list_images(folder.path)] == [
        "a.png",
        "b.png",
        "b_mask.png",
        "b_obstacle.png",
        "c.png",
        "c_mask.png",
        "c_obstacle.png",
    ]
    assert len(FolderDataset(folder.path, require_mask=False)) == 3
    assert not list((folder.path / HISTORY_DIR).glob("*_mask.png"))


def test_history_depth_is_bounded(root, monkeypatch):
    import core.label.store as store

    monkeypatch.setattr(store, "HISTORY_DEPTH", 3)
    folder = LabelFolder(root, "set")
    version = folder.load("b").version
    for width in range(1, 8):
        version = folder.save("b", _mask((0, 0, width, 12)), _mask((0, 0, 0, 0)), version)
    masks = [e for e in folder.history("b") if e.file_name == "b_mask.png"]
    assert len(masks) == 3
    # The newest three earlier versions: widths 4, 5 and 6 (7 is on disk).
    assert [int(read_mask(e.path).sum()) // 12 for e in masks] == [4, 5, 6]


# ---------------------------------------------------------------------------------------------
# Confinement


@pytest.mark.parametrize("path", ["..", "../..", "set/../..", "/etc", "/"])
def test_folders_outside_the_data_root_are_refused(root, path):
    with pytest.raises(ImageError, match="outside the data root"):
        LabelFolder(root, path)


def test_a_symlink_out_of_the_data_root_is_refused(root, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    write_png(outside / "secret.png", _image(9))
    (root / "link").symlink_to(outside, target_is_directory=True)
    with pytest.raises(ImageError, match="outside the data root"):
        LabelFolder(root, "link")
    with pytest.raises(ImageError, match="outside the data root"):
        LabelFolder(root, str(root / "link"))


def test_symlinked_files_leaving_the_root_are_not_read_or_written(root, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    write_png(outside / "x.png", _image(3))
    write_png(outside / "b_mask.png", _mask((0, 0, 1, 1)))
    folder = LabelFolder(root, "set")
    (folder.path / "x.png").symlink_to(outside / "x.png")
    assert "x" not in [e.name for e in folder.entries()]  # not listed
    with pytest.raises(ImageError, match="no such image"):
        folder.load("x")
    (folder.path / "b_mask.png").unlink()
    (folder.path / "b_mask.png").symlink_to(outside / "b_mask.png")
    with pytest.raises(ImageError, match="outside the data root"):
        folder.load("b")
    with pytest.raises(ImageError, match="outside the data root"):
        folder.save("b", _mask((0, 0, 2, 2)), _mask((0, 0, 0, 0)), folder.load("a").version)
    assert read_mask(outside / "b_mask.png").sum() == 1  # untouched


def test_history_symlinked_out_of_the_root_is_refused(root, tmp_path):
    outside = tmp_path / "outside-history"
    outside.mkdir()
    folder = LabelFolder(root, "set")
    (folder.path / HISTORY_DIR).symlink_to(outside, target_is_directory=True)
    loaded_version = folder.version("b")
    with pytest.raises(ImageError, match="outside the data root"):
        folder.save("b", _mask((0, 0, 2, 2)), _mask((0, 0, 0, 0)), loaded_version)
    assert not list(outside.iterdir())


@pytest.mark.parametrize("name", ["../set/a", "/etc/passwd", "a/../b", "missing"])
def test_only_listed_names_can_be_loaded_or_saved(root, name):
    folder = LabelFolder(root, "set")
    with pytest.raises(ImageError, match="no such image"):
        folder.load(name)
    with pytest.raises(ImageError, match="no such image"):
        folder.save(name, _mask((0, 0, 1, 1)), _mask((0, 0, 0, 0)), folder.version("a"))


def test_history_folder_cannot_be_opened_for_labelling(root):
    (root / "set" / HISTORY_DIR).mkdir()
    with pytest.raises(ImageError, match="history"):
        LabelFolder(root, f"set/{HISTORY_DIR}")


def test_masks_of_the_wrong_size_are_refused(root):
    folder = LabelFolder(root, "set")
    with pytest.raises(ValueError, match="is 3x2 but the image is 16x12"):
        folder.save(
            "a", np.zeros((2, 3), np.uint8), np.zeros((12, 16), np.uint8), folder.version("a")
        )


# ---------------------------------------------------------------------------------------------
# Two annotators


def test_second_annotator_gets_a_conflict_and_nothing_of_the_first_is_lost(root):
    annotator_a, annotator_b = LabelFolder(root, "set"), LabelFolder(root, "set")
    loaded_a, loaded_b = annotator_a.load("b"), annotator_b.load("b")
    mask_a, obstacle_a = _mask((0, 0, 5, 12)), _mask((1, 1, 3, 3))
    annotator_a.save("b", mask_a, obstacle_a, loaded_a.version)
    with pytest.raises(LabelConflict) as conflict:
        annotator_b.save("b", _mask((8, 0, 16, 12)), _mask((0, 0, 0, 0)), loaded_b.version)
    message = str(conflict.value)
    assert conflict.value.name == "b" and "b_mask.png" in conflict.value.files
    assert "changed on disk" in message and "Reload" in message and "copy" in message
    on_disk = annotator_a.load("b")
    assert on_disk.rail_mask.tolist() == mask_a.tolist()
    assert on_disk.obstacle_mask.tolist() == obstacle_a.tolist()
    assert (annotator_a.path / "b.txt").read_text() == "1 1 1 3 3\n"
    # B reloads and saves on top of A's version: allowed now.
    again = annotator_b.load("b")
    annotator_b.save(
        "b", again.rail_mask | _mask((8, 0, 16, 12)), again.obstacle_mask, again.version
    )


def test_conflicting_annotator_can_save_a_copy(root):
    folder = LabelFolder(root, "set")
    stale = folder.load("b").version
    folder.save("b", _mask((0, 0, 5, 12)), _mask((0, 0, 0, 0)), stale)
    mine = _mask((9, 0, 12, 12))
    with pytest.raises(LabelConflict):
        folder.save("b", mine, _mask((0, 0, 0, 0)), stale)
    copy = folder.save_copy("b", mine, _mask((0, 0, 0, 0)))
    assert copy == "b-copy1"
    assert folder.load(copy).rail_mask.tolist() == mine.tolist()
    assert folder.load(copy).image.tolist() == folder.load("b").image.tolist()
    assert folder.save_copy("b", mine, _mask((0, 0, 0, 0))) == "b-copy2"
    assert folder.load("b").rail_mask.sum() == 5 * 12  # the first annotator's labels stay


def test_concurrent_saves_from_one_base_exactly_one_wins(root):
    folder = LabelFolder(root, "set")
    base = folder.load("a").version
    barrier = threading.Barrier(8)
    outcome: dict[int, str] = {}

    def annotate(index: int) -> None:
        mine = LabelFolder(root, "set")
        barrier.wait()
        try:
            mine.save("a", _mask((index, 0, index + 1, 12)), _mask((0, 0, 0, 0)), base)
            outcome[index] = "saved"
        except LabelConflict:
            outcome[index] = "conflict"

    threads = [threading.Thread(target=annotate, args=(i,)) for i in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    winners = [i for i, result in outcome.items() if result == "saved"]
    assert len(winners) == 1 and len(outcome) == 8
    assert (
        folder.load("a").rail_mask.tolist() == _mask((winners[0], 0, winners[0] + 1, 12)).tolist()
    )


# ---------------------------------------------------------------------------------------------
# Crash safety


def _labels_on_disk(folder: LabelFolder, name: str) -> tuple[list, list, str]:
    path = folder.path
    rail = read_mask(path / f"{name}_mask.png", expected_shape=(12, 16)).tolist()
    obstacle = read_mask(path / f"{name}_obstacle.png", expected_shape=(12, 16)).tolist()
    return rail, obstacle, (path / f"{name}.txt").read_text()


def _saver(root: Path, masks: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Child process: save the given masks in turn, forever (until killed)."""
    folder = LabelFolder(root, "set")
    index = 0
    while True:
        rail, obstacle = masks[index % len(masks)]
        folder.save("a", rail, obstacle, folder.version("a"))
        index += 1


def test_save_killed_at_random_moments_leaves_whole_files(root, monkeypatch):
    """100 saves killed by SIGKILL at random moments: each file is the old or the new one, whole."""
    folder = LabelFolder(root, "set")
    first = (_mask((0, 0, 4, 12)), _mask((1, 1, 3, 3)))
    second = (_mask((6, 0, 16, 12)), _mask((0, 0, 0, 0)))
    folder.save("a", *first, folder.load("a").version)
    allowed = {
        "rail": [first[0].tolist(), second[0].tolist()],
        "obstacle": [first[1].tolist(), second[1].tolist()],
        "txt": ["1 1 1 3 3\n", "0 0 0 0 0\n"],
    }
    rng = random.Random(0)
    mid_write = 0
    temp_files: set[Path] = set()
    for _trial in range(100):
        pid = os.fork()
        if pid == 0:  # the child: save, alternating, until killed
            try:
                _saver(root, [second, first])
            finally:
                os._exit(1)
        time.sleep(rng.uniform(0.0, 0.02))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        rail, obstacle, txt = _labels_on_disk(folder, "a")
        assert rail in allowed["rail"] and obstacle in allowed["obstacle"] and txt in allowed["txt"]
        now = set(folder.path.glob(".a*.tmp"))
        mid_write += bool(now - temp_files)
        temp_files |= now
    # Killed writers leave temp files (dot-named, not images); the folder still lists 3 images and
    # a save right after the kills does not wait for a dead writer's lock.
    assert [e.name for e in folder.entries()] == ["a", "b", "c"]
    folder.save("a", *first, folder.version("a"))
    assert _labels_on_disk(folder, "a")[0] == first[0].tolist()
    # A later save clears temp files a dead writer left (once they are a minute old).
    monkeypatch.setattr("core.label.store.STALE_TEMP_S", -1.0)
    folder.save("a", *second, folder.version("a"))
    assert not list(folder.path.glob(".a*.tmp"))
    # Some kills did land inside a write (a temp file written, not yet renamed).
    assert mid_write >= 1, "no kill landed mid-write; the test did not test what it says"


@pytest.mark.parametrize("seed", range(30))
def test_failed_save_at_a_random_step_rolls_back_to_the_old_files(root, monkeypatch, seed):
    """os.replace / fsync / write raising at a random call: the old labels stay, whole."""
    import core.io.images

    folder = LabelFolder(root, "set")
    loaded = folder.load("c")
    before = _labels_on_disk(folder, "c")
    rng = random.Random(seed)
    target = rng.choice(["replace", "fsync", "write"])
    fail_at = rng.randint(1, 3)
    calls = {"n": 0}

    def failing(real):
        def wrapper(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] == fail_at:
                raise OSError(28, "No space left on device (injected)")
            return real(*args, **kwargs)

        return wrapper

    if target == "write":
        real_write = core.io.images.write_bytes
        monkeypatch.setattr("core.label.store.write_bytes", failing(real_write))
    else:
        monkeypatch.setattr(os, target, failing(getattr(os, target)))
    new_rail, new_obstacle = _mask((0, 0, 2, 12)), _mask((9, 9, 12, 11))
    try:
        folder.save("c", new_rail, new_obstacle, loaded.version)
    except OSError:
        monkeypatch.undo()
        assert _labels_on_disk(folder, "c") == before
        assert folder.version("c") == loaded.version  # the retry is not a conflict
    else:
        monkeypatch.undo()  # the fault was injected after the last write (e.g. a dir fsync)
        assert _labels_on_disk(folder, "c")[0] == new_rail.tolist()
        return
    folder.save("c", new_rail, new_obstacle, loaded.version)
    assert _labels_on_disk(folder, "c")[0] == new_rail.tolist()


def test_find_image_folders_skips_hidden_and_escaping_folders(root, tmp_path):
    from core.label.store import find_image_folders

    (root / "set" / HISTORY_DIR).mkdir()
    write_png(
        root / "set" / HISTORY_DIR / "a_mask.20250101T000000.000000Z.png", _mask((0, 0, 1, 1))
    )
    (root / "empty").mkdir()
    (root / "masks-only").mkdir()
    write_png(root / "masks-only" / "x_mask.png", _mask((0, 0, 1, 1)))
    (root / "deep" / "er").mkdir(parents=True)
    write_png(root / "deep" / "er" / "f.png", _image(1))
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    write_png(outside / "g.png", _image(2))
    (root / "link").symlink_to(outside, target_is_directory=True)
    assert find_image_folders(root) == ["deep/er", "set"]
    assert find_image_folders(root / "missing") == []
