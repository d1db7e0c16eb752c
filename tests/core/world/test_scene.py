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
    assert all(2.2 <= s.camera.height_m <= 3.5 for s in specs)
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


def test_colour_gain_errors_lie_near_the_temperature_axis():
    tints = []
    for seed in range(40):
        r, g, b = sample_scene(seed, width=480, height=270).sensor.colour_gain
        tints.append(g - 0.5 * (r + b))  # green-magenta component
    # Real white-balance errors are mostly blue-amber; magenta casts stay small.
    assert max(abs(t) for t in tints) < 0.05


def test_defocus_has_a_blurry_tail_and_some_sidings_are_dull():
    specs = [sample_scene(seed, width=1920, height=1080) for seed in range(80)]
    defocus = [s.sensor.defocus_px for s in specs]
    assert min(defocus) >= 0.5 and max(defocus) <= 2.5 + 1e-9
    assert max(defocus) > 1.7
    shine = [s.tracks[0].rail_shine for s in specs]
    assert min(shine) < 0.3 and max(shine) > 0.8
