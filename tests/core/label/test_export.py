"""Exports: the zip holds the folder format and no history; COCO RLE round-trips via pycocotools."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from core.io.images import write_png
from core.label import LabelFolder
from core.label.export import coco_dict, decode_rle, encode_rle, write_coco, write_zip, zip_bytes

# pycocotools 2.0.11 itself calls np.array(copy=False) on numpy 2; not ours to fix.
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


@pytest.fixture
def folder(tmp_path: Path) -> LabelFolder:
    root = tmp_path / "data"
    (root / "set").mkdir(parents=True)
    labelled = LabelFolder(root, "set")
    for index, name in enumerate(["a", "b", "c"]):
        write_png(labelled.path / f"{name}.png", np.full((6, 9, 3), 40 * index, np.uint8))
    rail = np.zeros((6, 9), np.uint8)
    rail[:, 3:6] = 1
    obstacle = np.zeros((6, 9), np.uint8)
    obstacle[2:4, 4:7] = 1
    version = labelled.save("a", rail, obstacle, labelled.version("a"))
    labelled.save("a", rail, np.zeros_like(obstacle), version)  # puts a_obstacle.png in history
    labelled.save("a", rail, obstacle, labelled.version("a"))
    labelled.save("b", rail, np.zeros_like(rail), labelled.version("b"))
    return labelled  # c is unlabelled


def test_zip_holds_images_masks_and_txt_but_no_history(folder, tmp_path):
    assert (folder.path / ".history").is_dir() and list((folder.path / ".history").iterdir())
    (folder.path / ".a_mask.png.x.tmp").write_bytes(b"a killed writer's leftover")
    archive = zipfile.ZipFile(io.BytesIO(zip_bytes(folder)))
    assert sorted(archive.namelist()) == [
        "a.png", "a.txt", "a_mask.png", "a_obstacle.png",
        "b.png", "b.txt", "b_mask.png", "b_obstacle.png",
        "c.png",
    ]  # fmt: skip
    assert archive.read("a_mask.png") == (folder.path / "a_mask.png").read_bytes()
    assert archive.read("a.txt") == b"1 4 2 7 4\n"
    out = write_zip(folder, tmp_path / "exports" / "set.zip")
    assert zipfile.ZipFile(out).namelist() == archive.namelist()
    assert not list(out.parent.glob(".*.tmp"))  # written via a temp file that was renamed


def test_rle_round_trip_with_pycocotools():
    from pycocotools import mask as mask_util

    rng = np.random.default_rng(0)
    mask = (rng.random((37, 53)) > 0.6).astype(np.uint8)
    rle = encode_rle(mask)
    assert isinstance(rle["counts"], str) and rle["size"] == [37, 53]
    json.dumps(rle)  # JSON-ready
    assert decode_rle(rle).tolist() == mask.tolist()
    raw = {"size": rle["size"], "counts": rle["counts"].encode()}
    assert mask_util.decode(raw).tolist() == mask.tolist()
    assert int(mask_util.area(raw)) == int(mask.sum())


def test_coco_export_decodes_to_the_saved_masks(folder, tmp_path):
    from pycocotools.coco import COCO

    path = write_coco(folder, tmp_path / "set.json")
    coco = COCO(str(path))  # pycocotools' own reader accepts it
    assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == ["rail", "obstacle"]
    images = {img["file_name"]: img for img in coco.dataset["images"]}
    assert sorted(images) == ["a.png", "b.png"]  # the unlabelled c is left out
    assert images["a.png"]["width"] == 9 and images["a.png"]["height"] == 6
    loaded = folder.load("a")
    by_category = {
        coco.loadCats(ann["category_id"])[0]["name"]: ann
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=[images["a.png"]["id"]]))
    }
    assert coco.annToMask(by_category["rail"]).tolist() == loaded.rail_mask.tolist()
    assert coco.annToMask(by_category["obstacle"]).tolist() == loaded.obstacle_mask.tolist()
    assert by_category["obstacle"]["bbox"] == [4.0, 2.0, 3.0, 2.0]  # COCO x, y, w, h
    assert by_category["obstacle"]["area"] == 6.0
    b_anns = coco.loadAnns(coco.getAnnIds(imgIds=[images["b.png"]["id"]]))
    assert [a["category_id"] for a in b_anns] == [1]  # no obstacle annotation for an empty mask
    assert coco_dict(folder) == json.loads(path.read_text())
