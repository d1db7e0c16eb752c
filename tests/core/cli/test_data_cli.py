import json

import pytest

from core.__main__ import build_parser, main
from core.data import synth
from core.world.obstacles import ObstacleBank
from tests.core.data.test_synth import fake_world


@pytest.fixture
def world(monkeypatch):
    monkeypatch.setattr(synth, "world_renderer", fake_world)
    small = ObstacleBank.procedural(0, n=4, px_per_m=40)  # the default bank takes seconds
    monkeypatch.setattr(ObstacleBank, "default", classmethod(lambda cls, seed, **kw: small))


def test_parser_knows_the_data_commands():
    parser = build_parser()
    args = parser.parse_args(["data", "fishy", "--out", "x", "--n", "3", "--size", "640x360"])
    assert args.action == "fishy" and args.n == 3 and args.size == (640, 360)
    assert args.obstacles_per_frame == 1
    for command in ("synth", "crops", "preview"):
        assert parser.parse_args(["data", command, "--out", "x"]).action == command


def test_bad_size_is_refused(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["data", "synth", "--out", "x", "--size", "big"])
    assert "1920x1080" in capsys.readouterr().err


def test_synth_with_obstacles_writes_a_frame_evaluation_set(world, tmp_path, capsys):
    out = tmp_path / "frames"
    args = ["data", "synth", "--out", str(out), "--n", "4", "--size", "640x360"]
    assert main(args + ["--obstacles", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["frames_with_obstacle"] == 4
    assert len(list(out.glob("s*_obstacle.png"))) == 4 and len(list(out.glob("s*.txt"))) == 4
    with pytest.raises(SystemExit):
        build_parser().parse_args(args + ["--obstacles", "2"])
    assert "must be in [0, 1]" in capsys.readouterr().err


def test_fishy_and_crops_end_to_end(world, tmp_path, capsys):
    out = tmp_path / "fishy"
    rc = main(
        [
            "data",
            "fishy",
            "--out",
            str(out),
            "--n",
            "2",
            "--seed",
            "4",
            "--size",
            "640x360",
            "--workers",
            "1",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["positives"] == 2 and summary["clean"] == 2
    assert len(list(out.glob("f*_obstacle.png"))) == 2 and len(list(out.glob("c*.txt"))) == 2
    assert json.loads((out / "stats.json").read_text())["positives"] == 2
    crops = tmp_path / "crops"
    args = ["--n", "2", "--size", "640x360", "--per-scene", "1", "--workers", "1"]
    rc = main(["data", "crops", "--out", str(crops), *args])
    assert rc == 0 and len(list(crops.glob("w*_mask.png"))) == 2
    assert json.loads((crops / "stats.json").read_text())["frames"] == 2  # one crop per frame


def test_label_alpha_labels_only_the_visible_object(world, tmp_path):
    from core.io.images import read_mask

    args = ["--n", "2", "--seed", "4", "--size", "640x360", "--workers", "1"]
    loose, tight = tmp_path / "loose", tmp_path / "tight"
    assert main(["data", "fishy", "--out", str(loose), *args]) == 0
    assert main(["data", "fishy", "--out", str(tight), *args, "--label-alpha", "0.5"]) == 0
    same = [  # a tighter label can reject a paste and redraw it; compare the unchanged ones
        p.name.replace(".png", "_obstacle.png")
        for p in loose.glob("f*[0-9].png")
        if (tight / p.name).is_file() and p.read_bytes() == (tight / p.name).read_bytes()
    ]
    assert same
    for name in same:
        a, b = read_mask(loose / name) > 0, read_mask(tight / name) > 0
        assert b.any() and not (b & ~a).any() and b.sum() < a.sum()  # a strict subset
    assert main(["data", "fishy", "--out", str(tmp_path / "x"), *args, "--label-alpha", "1"]) == 2


def test_missing_railsem19_is_a_clean_error(tmp_path, capsys):
    rc = main(["data", "crops", "--railsem19", str(tmp_path / "nope"), "--out", str(tmp_path)])
    assert rc == 2 and "RailSem19" in capsys.readouterr().err


def test_preview_writes_the_contact_sheet(tmp_path, monkeypatch):
    import numpy as np

    import core.world.preview as preview

    seen = {}

    def fake_sheet(seeds, **kwargs):
        seen["seeds"] = list(seeds)
        return np.zeros((18, 32, 3), np.uint8)

    monkeypatch.setattr(preview, "contact_sheet", fake_sheet)
    out = tmp_path / "sheet.png"
    assert main(["data", "preview", "--out", str(out), "--n", "3", "--seed", "10"]) == 0
    assert out.exists() and seen["seeds"] == [10, 11, 12]
