import json

import numpy as np
import pytest

from core.__main__ import main
from core.geometry.calibration import write_camera_toml
from core.geometry.camera import Camera
from core.io.images import read_image, read_mask, write_png

# Acceptance criterion of the issue: reprojecting a scene record reproduces the renderer's own
# rail mask. The renderer also removes pixels hidden by objects (platform edges, masts, bridge
# piers, tunnel portals), which the reprojection cannot know; the threshold allows for them.
MIN_IOU = 0.95


def synth(folder, n, size):
    assert (
        main(["data", "synth", "--out", str(folder), "--n", str(n), "--seed", "0", "--size", size])
        == 0
    )
    return sorted(folder.glob("s[0-9]*.json"))


def reprojected_ious(records, out_dir):
    ious = []
    for record in records:
        out = out_dir / f"{record.stem}_reprojected.png"
        assert main(["reproject", "--scene", str(record), "--out", str(out)]) == 0
        mask, truth = read_mask(out) > 0, read_mask(record.with_name(f"{record.stem}_mask.png")) > 0
        ious.append((mask & truth).sum() / max(1, (mask | truth).sum()))
    return np.array(ious)


@pytest.fixture(scope="module")
def few_scenes(tmp_path_factory):
    return synth(tmp_path_factory.mktemp("synth"), 3, "320x180")


def test_scene_records_reproject_to_the_rendered_masks(few_scenes, tmp_path, capsys):
    ious = reprojected_ious(few_scenes, tmp_path)
    assert ious.min() >= MIN_IOU, ious
    assert "IoU against s000000_mask.png" in capsys.readouterr().out


@pytest.mark.slow
def test_twenty_scene_records_reproject_to_the_rendered_masks(tmp_path):
    # python3 -m pytest -m slow tests/core/cli/test_reproject_cli.py (~30 s: rendering dominates)
    records = synth(tmp_path / "synth", 20, "480x270")
    ious = reprojected_ious(records, tmp_path)
    print(f"reprojection IoU over {len(ious)} scenes: mean {ious.mean():.4f}, min {ious.min():.4f}")
    assert len(ious) == 20 and ious.min() >= MIN_IOU, ious


def test_scene_size_option_scales_the_mask(few_scenes, tmp_path):
    out = tmp_path / "half.png"
    assert (
        main(["reproject", "--scene", str(few_scenes[0]), "--out", str(out), "--size", "160x90"])
        == 0
    )
    assert read_mask(out).shape == (90, 160)


def test_camera_and_track_map_with_overrides_and_overlay(tmp_path, capsys):
    camera = Camera(width=320, height=180, fx=300.0, fy=300.0, height_m=2.6, pitch_deg=4.0)
    write_camera_toml(tmp_path / "cam.toml", camera)
    (tmp_path / "track.csv").write_text("x_m,y_m\n100,0\n100,800\n")
    write_png(tmp_path / "frame.png", np.full((180, 320, 3), 90, np.uint8))
    base = [
        "reproject",
        "--camera",
        str(tmp_path / "cam.toml"),
        "--track",
        str(tmp_path / "track.csv"),
        "--pose",
        "100,0,0",
    ]
    assert main([*base, "--out", str(tmp_path / "a.png")]) == 0
    a = read_mask(tmp_path / "a.png")
    assert a.shape == (180, 320) and a[-1, 160] == 1 and a[:60].sum() == 0
    overlay_args = ["--overlay", str(tmp_path / "frame.png"), "--overlay-out"]
    assert (
        main(
            [
                *base,
                "--out",
                str(tmp_path / "b.png"),
                "--pitch",
                "8",
                *overlay_args,
                str(tmp_path / "overlay.png"),
            ]
        )
        == 0
    )
    b = read_mask(tmp_path / "b.png")
    # Looking further down moves the scene, and the far end of the track with it, up the frame.
    assert np.flatnonzero(b.any(axis=1))[0] < np.flatnonzero(a.any(axis=1))[0] - 5
    overlay = read_image(tmp_path / "overlay.png")
    assert (overlay[b > 0] != 90).any() and (overlay[b == 0] == 90).all()
    assert main([*base, "--out", str(tmp_path / "c.png"), "--gauge", "1.0"]) == 0
    assert read_mask(tmp_path / "c.png").sum() < 0.8 * a.sum()
    assert "overlay" in capsys.readouterr().out


def test_geojson_track_with_a_preset_camera(tmp_path):
    line = {"type": "LineString", "coordinates": [[8.0, 47.0], [8.0, 47.01]]}
    (tmp_path / "line.geojson").write_text(json.dumps(line))
    out = tmp_path / "m.png"
    args = ["reproject", "--camera", "tram-1280x720", "--track", str(tmp_path / "line.geojson")]
    assert main([*args, "--pose", "47.0,8.0,0", "--out", str(out), "--size", "320x180"]) == 0
    mask = read_mask(out)
    assert mask[-1, 160] == 1
    # Heading east: the line runs off to the left; the bottom centre is not on it.
    assert main([*args, "--pose", "47.0,8.0,90", "--out", str(out), "--size", "320x180"]) == 0
    assert read_mask(out)[-1, 160] == 0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--gauge", "1.0"], "--scene brings its own camera"),
        (["--overlay", "x.png"], "go together"),
    ],
)
def test_bad_combinations_exit_2(few_scenes, tmp_path, capsys, extra, message):
    args = ["reproject", "--scene", str(few_scenes[0]), "--out", str(tmp_path / "m.png"), *extra]
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_errors_exit_2_with_a_message(tmp_path, capsys):
    out = ["--out", str(tmp_path / "m.png")]
    assert main(["reproject", *out]) == 2
    assert "give --scene" in capsys.readouterr().err
    assert main(["reproject", "--camera", "nope", "--track", "t.csv", *out]) == 2
    assert "no preset of that name" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text('{"scene": {"seed": 1}}')
    assert main(["reproject", "--scene", str(tmp_path / "bad.json"), *out]) == 2
    assert "not a SceneSpec record" in capsys.readouterr().err
    (tmp_path / "t.csv").write_text("x_m,y_m\n0,0\n0,100\n")
    (tmp_path / "c.toml").write_text("[intrinsics]\nwidth = 320\n")
    assert (
        main(
            [
                "reproject",
                "--camera",
                str(tmp_path / "c.toml"),
                "--track",
                str(tmp_path / "t.csv"),
                *out,
            ]
        )
        == 2
    )
    assert "missing intrinsics" in capsys.readouterr().err
    assert main(["reproject", "--list-presets"]) == 0
    assert "tram-1280x720" in capsys.readouterr().out
