import json

import numpy as np
import pytest
from PIL import Image

from core.data.railsem19 import RailSem19, rail_mask_from_ids, read_pairs

PAIR = {"label": "rail", "polyline-pair": [[[20, 59], [28, 30]], [[40, 59], [34, 30]]]}


def make_rs19(root, official=False, names=("rs00000", "rs00001")):
    sub = "rs19_val" if official else ""
    dirs = {k: root / k / sub for k in ("jpgs", "uint8", "jsons")}
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        Image.fromarray(np.full((60, 80, 3), 100, np.uint8)).save(dirs["jpgs"] / f"{name}.jpg")
        ids = np.zeros((60, 80), np.uint8)
        ids[30:, 25:35] = 12 if i == 0 else 3  # the second frame is tram-only
        ids[30:, 20:25] = 17
        ids[30:, 35:40] = 15  # trackbed: not rail
        Image.fromarray(ids).save(dirs["uint8"] / f"{name}.png")
        record = {"objects": [PAIR, {"label": "pole", "polygon": [[0, 0], [1, 1]]}]}
        (dirs["jsons"] / f"{name}.json").write_text(json.dumps(record))
    return root


@pytest.mark.parametrize("official", [False, True])
def test_reads_both_layouts_and_skips_frames_without_rail_track(tmp_path, official):
    ds = RailSem19(make_rs19(tmp_path, official))
    assert len(ds) == 2
    frames = list(ds.frames())
    assert [f.name for f in frames] == ["rs00000"]
    frame = frames[0]
    assert frame.rail_mask.dtype == np.uint8 and frame.rail_mask.sum() == 30 * 15  # ids 12 + 17
    assert frame.rail_mask[40, 37] == 0  # trackbed
    assert len(frame.pairs) == 1
    np.testing.assert_array_equal(frame.pairs[0].left, [[20, 59], [28, 30]])


def test_rail_ids_and_name_range(tmp_path):
    ids = np.array([[3, 12, 15, 16, 17, 18, 0]], np.uint8)
    np.testing.assert_array_equal(rail_mask_from_ids(ids), [[1, 1, 0, 0, 1, 1, 0]])
    ds = RailSem19(make_rs19(tmp_path), start="rs00001")
    assert ds.names == ["rs00001"]
    with pytest.raises(FileNotFoundError, match="name range"):
        RailSem19(tmp_path, start="rs09000")
    with pytest.raises(FileNotFoundError, match="RailSem19"):
        RailSem19(tmp_path / "jpgs")


def test_bad_json(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("{")
    with pytest.raises(ValueError, match="JSON"):
        read_pairs(path)
    path.write_text(json.dumps({"objects": [{"polyline-pair": [[[0, 0]]]}]}))
    with pytest.raises(ValueError, match="two polylines"):
        read_pairs(path)
