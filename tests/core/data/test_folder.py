import numpy as np
import pytest
from PIL import Image

from core.data.folder import FolderDataset, Sample, parse_label, write_sample
from core.io.images import ImageError


def _sample(name="a", flag=True):
    image = np.zeros((8, 10, 3), np.uint8)
    image[2:5, 3:6] = 255
    mask = np.zeros((8, 10), np.uint8)
    mask[:, 2:8] = 1
    obstacle = np.zeros((8, 10), np.uint8)
    if flag:
        obstacle[2:5, 3:6] = 1
    return Sample(
        name, image, mask, obstacle if flag else None, flag, (3, 2, 6, 5) if flag else None
    )


def test_round_trip(tmp_path):
    write_sample(tmp_path, _sample("pos"))
    write_sample(tmp_path, _sample("neg", flag=False))
    assert (tmp_path / "pos.txt").read_text() == "1 3 2 6 5\n"
    assert (tmp_path / "neg.txt").read_text() == "0 0 0 0 0\n"
    ds = FolderDataset(tmp_path)
    assert ds.names == ["neg", "pos"]
    neg, pos = ds[0], ds[1]
    assert not neg.has_obstacle and neg.box is None and neg.obstacle_mask is None
    assert pos.has_obstacle and pos.box == (3, 2, 6, 5)
    np.testing.assert_array_equal(pos.rail_mask, _sample().rail_mask)
    np.testing.assert_array_equal(pos.image, _sample().image)
    assert len(list(ds)) == 2


def test_a_root_relative_to_the_working_directory_reads(tmp_path, monkeypatch):
    # Regression: a relative root was joined onto itself ("set/set/a.png") by the path check.
    write_sample(tmp_path / "set", _sample("pos"))
    monkeypatch.chdir(tmp_path)
    sample = FolderDataset("set")[0]
    assert sample.name == "pos" and sample.box == (3, 2, 6, 5)


def test_reads_0_255_masks_and_derives_labels(tmp_path):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "x.png")
    Image.fromarray(np.array([[0, 255, 255, 0]] * 4, np.uint8)).save(tmp_path / "x_mask.png")
    obstacle = np.zeros((4, 4), np.uint8)
    obstacle[1, 1] = 255
    Image.fromarray(obstacle).save(tmp_path / "x_obstacle.png")
    sample = FolderDataset(tmp_path)[0]
    assert set(np.unique(sample.rail_mask)) == {0, 1}
    assert sample.has_obstacle and sample.box == (1, 1, 2, 2)  # no .txt: from the obstacle mask


def test_errors_for_missing_and_mismatched_files(tmp_path):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "x.png")
    with pytest.raises(ImageError, match="no rail mask"):
        FolderDataset(tmp_path)[0]
    Image.fromarray(np.zeros((5, 4), np.uint8)).save(tmp_path / "x_mask.png")
    with pytest.raises(ImageError, match="exactly the image's size"):
        FolderDataset(tmp_path)[0]
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "x_mask.png")
    with pytest.raises(ImageError, match="no label file"):
        FolderDataset(tmp_path)[0]
    assert not FolderDataset(tmp_path, require_labels=False)[0].has_obstacle
    (tmp_path / "x.txt").write_text("1 0 0 9 9\n")
    with pytest.raises(ValueError, match="outside"):
        FolderDataset(tmp_path)[0]
    with pytest.raises(ImageError, match="not a folder"):
        FolderDataset(tmp_path / "missing")


@pytest.mark.parametrize(
    "text, match",
    [
        ("1 2 3", "5 integers"),
        ("2 0 0 1 1", "flag"),
        ("0 1 1 2 2", "all-zero"),
        ("a b c d e", "integers"),
    ],
)
def test_parse_label_errors(text, match):
    with pytest.raises(ValueError, match=match):
        parse_label(text, (10, 10))


def test_write_sample_checks(tmp_path):
    with pytest.raises(ValueError, match="bad sample name"):
        write_sample(tmp_path, _sample("../evil"))
    with pytest.raises(ValueError, match="bad sample name"):
        write_sample(tmp_path, _sample("x_mask"))
    bad = _sample()
    with pytest.raises(ValueError, match="0/1"):
        write_sample(tmp_path, Sample("b", bad.image, bad.rail_mask * 255, None, False, None))
    with pytest.raises(ValueError, match="differs"):
        write_sample(tmp_path, Sample("b", bad.image, bad.rail_mask[:4], None, False, None))
    assert not list(tmp_path.iterdir())
