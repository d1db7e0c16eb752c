import json

import numpy as np
import pytest

from core.geometry.track import Segment
from core.world.scene import SceneSpec, TrackSpec, build_tracks, sample_scene


def test_same_seed_same_spec_and_json_round_trip():
    for seed in range(12):
        spec = sample_scene(seed, width=480, height=270)
        assert sample_scene(seed, width=480, height=270) == spec
        record = json.loads(json.dumps(spec.to_json()))
        assert SceneSpec.from_json(record) == spec
        assert len(record["centrelines"]) == len(spec.tracks)


def test_different_seeds_differ():
    assert sample_scene(1) != sample_scene(2)


def test_variety_over_seeds():
    specs = [sample_scene(seed) for seed in range(80)]
    fx = [s.camera.fx for s in specs]
    assert min(fx) < 1500 and max(fx) > 3500
    assert all(1.7 <= s.camera.height_m <= 4.0 for s in specs)
    horizon = [s.camera.horizon_row() / s.height for s in specs]
    assert 0.2 < min(horizon) and max(horizon) < 0.6
    counts = {len([t for t in s.tracks if t.role != "diverging"]) for s in specs}
    assert {1, 2, 3} <= counts
    assert any(t.role == "diverging" for s in specs for t in s.tracks)
    assert {"concrete", "wood"} <= {t.sleeper for s in specs for t in s.tracks}
    assert any(len(s.tracks[0].segments) > 1 for s in specs)  # curves
    assert len({s.ground.surface for s in specs}) >= 5
    assert len({s.lighting.time_of_day for s in specs}) == 4
    kinds = {o.kind for s in specs for o in s.objects}
    assert {"mast", "platform", "treeline", "bush"} <= kinds


def test_without_track_has_no_tracks():
    spec = sample_scene(5, with_track=False)
    assert spec.tracks == () and not spec.has_track
    assert not any(o.kind in ("mast", "platform") for o in spec.objects)


def test_build_tracks_geometry():
    spec = sample_scene(0, width=480, height=270)
    tracks = build_tracks(spec)
    main = tracks[0]
    # The main track passes under the camera (x ~ 0 at y = 0) heading forward.
    at_camera = np.argmin(np.abs(main.centreline_xy[:, 1]))
    assert abs(main.centreline_xy[at_camera, 0]) < 0.3
    for track, track_spec in zip(tracks[1:], spec.tracks[1:], strict=True):
        if track_spec.role == "parallel":
            gap = np.linalg.norm(track.centreline_xy[0] - main.centreline_xy[0])
            assert gap == pytest.approx(abs(track_spec.offset_m), abs=1e-6)


def test_invalid_specs_raise():
    spec = sample_scene(0, width=480, height=270)
    with pytest.raises(ValueError, match="role"):
        TrackSpec(role="siding", segments=(Segment.straight(10.0),))
    with pytest.raises(ValueError, match="camera size"):
        SceneSpec(seed=0, width=100, height=100, camera=spec.camera, tracks=())
    record = spec.to_json()
    record["ground"]["colourfulness"] = 1
    with pytest.raises(ValueError, match="unknown keys"):
        SceneSpec.from_json(record)
    with pytest.raises(ValueError, match="seed"):
        sample_scene(-1)


def _log_casts(specs):
    gains = np.log(np.array([s.sensor.colour_gain for s in specs]))  # (N, 3) R, G, B
    temperature = gains[:, 2] - gains[:, 0]  # > 0: cold blue
    tint = gains[:, 1] - 0.5 * (gains[:, 0] + gains[:, 2])  # > 0: green, < 0: magenta
    return temperature, tint


def test_white_balance_goes_blue_green_and_amber_but_hardly_magenta():
    specs = [sample_scene(seed, width=480, height=270) for seed in range(200)]
    temperature, tint = _log_casts(specs)
    blue, green, amber = temperature > 0.15, tint > 0.05, temperature < -0.15
    # Real footage goes green or blue about a quarter of the time; the world a bit more often
    # because its materials lean warm. The small everyday errors (the old look) stay common.
    assert 0.25 <= np.mean(blue | green) <= 0.5
    assert 0.1 <= np.mean(amber) <= 0.35
    # (cooler_light pulls a fifth of the neutral training frames toward blue on top.)
    assert np.mean((np.abs(temperature) < 0.12) & (np.abs(tint) < 0.04)) >= 0.25
    assert temperature.max() > 0.5 and temperature.min() < -0.4 and tint.max() > 0.25
    # Magenta casts turned grey ballast pink or violet: they stay small and rare.
    assert tint.min() > -0.25 and np.mean(tint < -0.1) < 0.1


def test_defocus_has_a_blurry_tail_and_some_sidings_are_dull():
    specs = [sample_scene(seed, width=1920, height=1080) for seed in range(200)]
    defocus = np.array([s.sensor.defocus_px for s in specs])
    assert defocus.min() >= 0.5 and defocus.max() <= 8.0 + 1e-9
    assert np.mean(defocus < 1.9) > 0.5  # most frames keep the old, slightly soft look
    assert 0.1 < np.mean(defocus > 2.6) < 0.4  # dirty windscreens, focus hunting, video stills
    assert defocus.max() > 4.5
    shine = [s.tracks[0].rail_shine for s in specs]
    assert min(shine) < 0.3 and max(shine) > 0.8


def test_sensor_styles_vary_both_ways_and_scale_with_the_frame():
    specs = [sample_scene(seed, width=1920, height=1080) for seed in range(200)]
    contrast = np.array([s.sensor.contrast for s in specs])
    assert contrast.min() >= 0.75 and contrast.max() <= 3.2
    assert np.mean(contrast < 1.0) > 0.15 and np.mean(contrast > 1.8) > 0.15
    sharpen = np.array([s.sensor.sharpen for s in specs])
    assert 0.3 < np.mean(sharpen > 0) < 0.7
    exposure = np.log([s.sensor.exposure for s in specs])
    assert exposure.min() < -0.4 and exposure.max() > 0.4
    zoom = np.array([s.sensor.motion_zoom for s in specs])
    assert zoom.max() <= 0.05 and np.mean(zoom > 0.012) > 0.05
    # Video stills: heavy compression on a fair share of frames.
    assert np.mean([0 < s.sensor.jpeg_quality < 60 for s in specs]) > 0.2
    half = sample_scene(7, width=960, height=540).sensor
    full = sample_scene(7, width=1920, height=1080).sensor
    assert half.defocus_px == pytest.approx(full.defocus_px / 2)
    assert half.motion_px == pytest.approx(full.motion_px / 2)


def test_track_geometry_covers_tight_curves_close_tracks_and_low_cameras():
    specs = [sample_scene(seed, width=480, height=270) for seed in range(200)]
    heights = np.array([s.camera.height_m for s in specs])
    assert heights.min() < 2.0 and heights.max() > 3.7

    def radii(spec):
        return [
            1.0 / abs(seg.curvature_end)
            for seg in spec.tracks[0].segments
            if seg.curvature_end != 0 and seg.curvature_start == seg.curvature_end
        ]

    main_line = [r for s in specs if not s.ground.embedded for r in radii(s)]
    assert min(main_line) < 200.0 and max(main_line) > 1500.0
    tram = [r for s in specs if s.ground.embedded for r in radii(s)]
    assert tram and min(tram) < 80.0
    gaps = [
        abs(t.offset_m)
        for s in specs
        for t in s.tracks
        if t.role == "parallel" and not s.ground.embedded
    ]
    assert min(gaps) < 3.7  # British six-foot spacing, old lines
    switched = np.mean([any(t.role == "diverging" for t in s.tracks) for s in specs])
    assert 0.4 < switched < 0.7
    assert any(t.role == "diverging" for s in specs if s.ground.embedded for t in s.tracks)


def test_scene_draws_after_camera_tracks_and_sensor_keep_their_values():
    # The wider camera, track and sensor distributions take their extra draws from spawned child
    # generators, so the scene generator's own stream is unchanged: its last draw, the texture
    # seed, has the values it had before they came in.
    seeds = [sample_scene(s, width=480, height=270).texture_seed for s in range(5)]
    assert seeds == [1534631622, 1059936854, 448952328, 270623422, 42568803]
