"""World content: snow, wet ballast, leaves, overgrowth, embedded surfaces, road markings, shadows,
mist and the held-out world style. Small straight-track scenes whose answers can be seen."""

import dataclasses
import json
import math

import numpy as np
import pytest

from core.geometry.camera import Camera
from core.geometry.track import Segment
from core.world import render as render_module
from core.world import scene as scene_module
from core.world.colour import LUMA
from core.world.render import render
from core.world.scene import (
    BALLAST_NAMES,
    EMBEDDED_COLOURS,
    EMBEDDED_SURFACES,
    HELDOUT_BALLAST,
    HELDOUT_EMBEDDED,
    HELDOUT_WEATHER,
    GroundSpec,
    LightingSpec,
    Pole,
    RoadMarkings,
    SceneSpec,
    SensorSpec,
    SkySpec,
    TrackSpec,
    WeatherSpec,
    sample_scene,
)
from core.world.textures import texture

W, H = 160, 90
GAUGE, HEAD = 1.435, 0.07


def straight_spec(ground=None, objects=(), sky=None, lighting=None, weather=None) -> SceneSpec:
    """Straight ballasted track, camera looking down the track, no sensor degradations."""
    camera = Camera(width=W, height=H, fx=150.0, fy=150.0, height_m=2.5, pitch_deg=12.0)
    return SceneSpec(
        seed=3,
        width=W,
        height=H,
        camera=camera,
        tracks=(TrackSpec(role="main", segments=(Segment.straight(800.0),)),),
        ground=ground or GroundSpec(),
        sky=sky or SkySpec(cloud_cover=0.0, hill_height_deg=0.0, treeline_height_deg=0.0),
        lighting=lighting or LightingSpec(),
        weather=weather or WeatherSpec(),
        sensor=SensorSpec(vignette=0.0, defocus_px=0.0, noise_sigma=0.0, shot_noise=0.0),
        objects=tuple(objects),
    )


def with_ground(spec: SceneSpec, **changes) -> SceneSpec:
    return dataclasses.replace(spec, ground=dataclasses.replace(spec.ground, **changes))


def lateral_x(spec: SceneSpec) -> np.ndarray:
    """(H, W) world x (metres right of the track centre) of each pixel's ground point; nan = sky."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    points, valid = spec.camera.ground_points(u, v)
    return np.where(valid, points[..., 0], np.nan)


def near_rows(spec: SceneSpec) -> np.ndarray:
    """(H, W) bool: the ground within 25 m of the camera (where single stones and leaves show)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    points, valid = spec.camera.ground_points(u, v)
    return valid & (points[..., 1] < 25.0)


def luma(image: np.ndarray) -> np.ndarray:
    return image.astype(np.float64) @ LUMA


# ---- the held-out style ------------------------------------------------------------------------
def test_train_style_never_draws_the_heldout_options():
    for seed in range(200):
        spec = sample_scene(seed, width=320, height=180)
        assert spec.style == "train"
        assert spec.ground.ballast_kind in BALLAST_NAMES
        assert spec.ground.embedded != HELDOUT_EMBEDDED
        assert spec.weather.condition == "" and spec.weather.mist == 0.0


def test_heldout_style_always_draws_them_and_embeds_a_third():
    specs = [sample_scene(seed, width=320, height=180, style="heldout") for seed in range(200)]
    assert all(s.style == "heldout" for s in specs)
    assert all(s.ground.ballast_kind == HELDOUT_BALLAST for s in specs)
    assert all(s.weather.condition == HELDOUT_WEATHER and s.weather.mist > 0 for s in specs)
    assert all(s.ground.wetness >= 0.6 for s in specs)
    embedded = [s.ground.embedded for s in specs]
    assert set(embedded) == {"", HELDOUT_EMBEDDED}
    assert 0.2 < embedded.count(HELDOUT_EMBEDDED) / len(specs) < 0.4


def test_style_is_recorded_and_round_trips():
    spec = sample_scene(4, width=320, height=180, style="heldout")
    record = json.loads(json.dumps(spec.to_json()))
    assert record["style"] == "heldout" and record["weather"]["condition"] == HELDOUT_WEATHER
    assert SceneSpec.from_json(record) == spec
    assert sample_scene(4, width=320, height=180, style="heldout") == spec
    with pytest.raises(ValueError, match="style"):
        sample_scene(4, style="test")


def test_train_world_draws_the_new_content_sometimes():
    specs = [sample_scene(seed, width=320, height=180) for seed in range(300)]
    grounds = [s.ground for s in specs]
    assert {"asphalt", "cobbles", "paving", "grass"} <= {g.embedded for g in grounds}
    assert any(g.snow_cover > 0 and g.surface != "snow" for g in grounds)
    assert any(g.leaves > 0 for g in grounds) and any(g.overgrowth > 0 for g in grounds)
    assert any(g.markings.lane_offsets_m for g in grounds)
    assert any(g.markings.zebra_s_m for g in grounds)
    # Rain falls on wet ground.
    assert all(s.ground.wetness >= 0.5 for s in specs if s.weather.rain > 0)
    for g in grounds:
        assert 0 <= g.leaves <= 1 and 0 <= g.overgrowth <= 1 and 0 <= g.snow_cover <= 1


def test_new_fields_round_trip_and_validate():
    spec = with_ground(
        straight_spec(),
        embedded="paving",
        leaves=0.5,
        markings=RoadMarkings(lane_offsets_m=(2.0, -2.5), dash_m=3.0, gap_m=6.0, zebra_s_m=(20.0,)),
    )
    spec = dataclasses.replace(spec, weather=WeatherSpec(condition=HELDOUT_WEATHER, mist=0.02))
    assert SceneSpec.from_json(json.loads(json.dumps(spec.to_json()))) == spec
    with pytest.raises(ValueError, match="embedded"):
        GroundSpec(embedded="gravel")
    with pytest.raises(ValueError, match="leaves"):
        GroundSpec(leaves=1.5)
    with pytest.raises(ValueError, match="condition"):
        WeatherSpec(condition="hail")


# ---- appearance: each element changes the image as intended, never the rail mask --------------
def test_snow_brightens_ballast_between_the_rails_and_leaves_rail_heads_dark():
    spec = with_ground(straight_spec(), surface="grass")
    clear = render(spec, effects=False)
    snowy = render(with_ground(spec, snow_cover=0.6), effects=False)
    np.testing.assert_array_equal(clear.rail_mask, snowy.rail_mask)
    x = lateral_x(spec)
    near = near_rows(spec)
    between = near & (np.abs(x) < GAUGE / 2 - 0.1)
    head = near & (np.abs(np.abs(x) - (GAUGE + HEAD) / 2) < 0.01)
    assert between.sum() > 50 and head.sum() > 5
    gain = luma(snowy.image) - luma(clear.image)
    assert gain[between].mean() > 15.0
    # Far away a head is narrower than a pixel and shares it with the snowy ballast.
    assert np.median(np.abs(gain[head])) < 1.0
    # Patchy: with less snow, some ballast between the rails stays free of it.
    patchy = render(with_ground(spec, snow_cover=0.3), effects=False)
    gain = luma(patchy.image) - luma(clear.image)
    assert 0.05 < (gain[between] < 5.0).mean() < 0.95


def test_wet_ballast_is_darker_and_glossier_far_away():
    spec = straight_spec()
    dry = render(spec, effects=False)
    wet = render(with_ground(spec, wetness=0.9), effects=False)
    np.testing.assert_array_equal(dry.rail_mask, wet.rail_mask)
    x = lateral_x(spec)
    ballast = near_rows(spec) & (np.abs(x) < GAUGE / 2 - 0.1)
    assert luma(wet.image)[ballast].mean() < 0.85 * luma(dry.image)[ballast].mean()


def test_leaves_are_orange_brown_and_stay_off_the_rail_heads():
    spec = straight_spec()
    bare = render(spec, effects=False)
    autumn = render(with_ground(spec, leaves=0.9), effects=False)
    np.testing.assert_array_equal(bare.rail_mask, autumn.rail_mask)
    x = lateral_x(spec)
    near = near_rows(spec)
    changed = near & (np.abs(autumn.image.astype(int) - bare.image.astype(int)).sum(axis=2) > 20)
    assert changed.sum() > 30
    warm = lambda im: im[..., 0].astype(float) - im[..., 2]  # noqa: E731
    assert warm(autumn.image)[changed].mean() > warm(bare.image)[changed].mean() + 10
    head = near & (np.abs(np.abs(x) - (GAUGE + HEAD) / 2) < 0.01)
    between = near & (np.abs(x) < GAUGE / 2 - 0.1)
    # Heads narrower than a pixel share it with the leaves beside them; wide ones stay clear.
    assert changed[head].mean() < 0.5 * changed[between].mean()


def test_overgrowth_greens_the_ballast_between_the_rails():
    spec = straight_spec()
    bare = render(spec, effects=False)
    weedy = render(with_ground(spec, overgrowth=0.9), effects=False)
    np.testing.assert_array_equal(bare.rail_mask, weedy.rail_mask)
    between = near_rows(spec) & (np.abs(lateral_x(spec)) < GAUGE / 2 - 0.1)
    green = lambda im: im[..., 1].astype(float) - 0.5 * (im[..., 0] + im[..., 2])  # noqa: E731
    assert green(weedy.image)[between].mean() > green(bare.image)[between].mean() + 2


@pytest.mark.parametrize("surface", [e for e in EMBEDDED_SURFACES if e])
def test_embedded_surfaces_fill_the_track_bed_only(surface):
    base = with_ground(straight_spec(), surface="soil", embedded="asphalt", embed_half_m=1.3)
    reference = render(base, effects=False)
    dark, light = EMBEDDED_COLOURS[surface]
    spec = with_ground(base, embedded=surface, embed_dark=dark, embed_light=light)
    out = render(spec, effects=False)
    np.testing.assert_array_equal(out.rail_mask, reference.rail_mask)
    x = lateral_x(spec)
    outside = np.abs(x) > 1.5
    np.testing.assert_array_equal(out.image[outside], reference.image[outside])
    if surface != "asphalt":
        bed = near_rows(spec) & (np.abs(x) < GAUGE / 2 - 0.1)
        assert np.abs(out.image[bed].astype(int) - reference.image[bed]).mean() > 5
    assert render(spec, effects=False).image.tobytes() == out.image.tobytes()


def test_road_markings_are_bright_lines_on_the_asphalt():
    spec = with_ground(straight_spec(), surface="asphalt", embedded="asphalt")
    plain = render(spec, effects=False)
    lines = RoadMarkings(lane_offsets_m=(2.5,), lane_width_m=0.15, zebra_s_m=(28.0,))
    painted = render(with_ground(spec, markings=lines), effects=False)
    np.testing.assert_array_equal(plain.rail_mask, painted.rail_mask)
    x = lateral_x(spec)
    near = near_rows(spec)
    on_line = near & (np.abs(x - 2.5) < 0.03)
    away = near & (np.abs(x - 3.5) < 0.3)
    gain = luma(painted.image) - luma(plain.image)
    assert gain[on_line].mean() > 40.0
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    points, valid = spec.camera.ground_points(u, v)
    # s is measured from the track start, 8 m behind the camera: the crossing lies at y 20-24 m.
    before_zebra = valid & (points[..., 1] < 18.0)
    assert np.abs(gain[away & before_zebra]).max() < 1.0
    # The zebra crossing paints stripes across the track, also between the rails (not on heads).
    crossing = valid & (np.abs(points[..., 1] - 22.0) < 1.0) & (np.abs(x) < 0.6)
    assert gain[crossing].max() > 40.0


def test_a_pole_shadow_darkens_what_it_covers_and_nothing_else():
    # The pole stands 3 m behind the camera (not in view); the sun behind it throws its shadow
    # forward across the track.
    sky = SkySpec(
        cloud_cover=0.0,
        hill_height_deg=0.0,
        treeline_height_deg=0.0,
        sun_azimuth_deg=150.0,
        sun_elevation_deg=20.0,
    )
    spec = straight_spec(sky=sky, lighting=LightingSpec(ambient=0.5, sun=0.8))
    pole = Pole(s_m=5.0, lateral_m=6.0, height_m=9.0, width_m=0.3)
    lit = render(spec, effects=False)
    shaded = render(dataclasses.replace(spec, objects=(pole,)), effects=False)
    np.testing.assert_array_equal(lit.rail_mask, shaded.rail_mask)
    diff = luma(shaded.image) - luma(lit.image)
    assert diff.min() < -20.0
    assert diff.max() <= 1.0  # nothing brightens
    assert (diff < -5).mean() < 0.2  # a thin shadow, not the whole ground
    # No sun, no shadow.
    dull = dataclasses.replace(spec, lighting=LightingSpec(ambient=0.9, sun=0.0))
    assert (
        render(dull, effects=False).image.tobytes()
        == render(dataclasses.replace(dull, objects=(pole,)), effects=False).image.tobytes()
    )


def test_offframe_shade_darkens_patches_of_ground_and_track_in_sun_only():
    sky = SkySpec(cloud_cover=0.0, hill_height_deg=0.0, treeline_height_deg=0.0)
    spec = straight_spec(sky=sky, lighting=LightingSpec(ambient=0.5, sun=0.8))

    def shade(depth, sun=0.8):
        lighting = dataclasses.replace(spec.lighting, offframe_shade=depth, sun=sun)
        return render(dataclasses.replace(spec, lighting=lighting), effects=False)

    lit = render(spec, effects=False)
    shaded = shade(1.0)
    np.testing.assert_array_equal(lit.rail_mask, shaded.rail_mask)
    diff = luma(shaded.image) - luma(lit.image)
    ground = ~np.isnan(lateral_x(spec))
    dark = diff < -10.0
    assert diff.max() <= 1.0  # nothing brightens
    assert 0.1 < dark[ground].mean() < 0.9  # patches, not the whole ground
    assert dark[lit.rail_mask > 0].any()  # over the track too
    assert not dark[~ground].any()  # never the sky
    half = luma(shade(0.5).image) - luma(lit.image)
    assert diff[dark].mean() < half[dark].mean() < 0.0  # shallower shade, lighter
    # Under an overcast sky there is no shade to see.
    assert shade(1.0, sun=0.0).image.tobytes() == shade(0.0, sun=0.0).image.tobytes()


def test_offframe_shade_is_drawn_in_sunny_training_scenes_only():
    specs = [sample_scene(seed, width=320, height=180) for seed in range(300)]
    sunny = [s for s in specs if s.lighting.time_of_day == "day" and s.lighting.sun > 0]
    shaded = [s.lighting.offframe_shade for s in sunny if s.lighting.offframe_shade > 0]
    assert 0.5 < len(shaded) / len(sunny) < 0.7
    assert min(shaded) >= 0.5 and max(shaded) <= 1.0
    assert all(s.lighting.offframe_shade == 0 for s in specs if s.lighting.time_of_day != "day")
    held = [sample_scene(seed, width=320, height=180, style="heldout") for seed in range(100)]
    assert all(s.lighting.offframe_shade == 0 for s in held)
    record = json.loads(json.dumps(sunny[0].to_json()))
    assert SceneSpec.from_json(record) == sunny[0]
    with pytest.raises(ValueError, match="offframe_shade"):
        LightingSpec(offframe_shade=1.5)


def test_cooler_light_pulls_a_fifth_of_neutral_training_frames_toward_blue(monkeypatch):
    def scenes(style="train", count=300):
        return [sample_scene(s, width=320, height=180, style=style) for s in range(count)]

    cooled = scenes()
    monkeypatch.setattr(scene_module, "COOL_LIGHT_PROBABILITY", 0.0)
    plain = scenes()
    changed = [(c, p) for c, p in zip(cooled, plain, strict=True) if c != p]
    assert 0.1 < len(changed) / len(plain) < 0.25  # a fifth, less the frames with a warm cast
    for c, p in changed:
        # Only the gains move, and toward blue: B / R rises, and brightness stays (luma ~1).
        assert dataclasses.replace(c, sensor=p.sensor) == p
        before, after = np.array(p.sensor.colour_gain), np.array(c.sensor.colour_gain)
        assert after[2] / after[0] > before[2] / before[0]
        assert abs(LUMA @ after - LUMA @ before) < 0.1
        assert all(0.6 <= g <= 1.6 for g in c.sensor.colour_gain)
        assert math.log(before[2] / before[0]) >= -scene_module.WARM_CAST  # warm casts are kept
    # The held-out style never draws it: its scenes are the same whatever the probability.
    held = scenes("heldout", 60)
    monkeypatch.setattr(scene_module, "COOL_LIGHT_PROBABILITY", 1.0)
    assert scenes("heldout", 60) == held


def test_cast_shadow_geometry():
    sun = np.array([0.0, math.cos(math.radians(45.0)), math.sin(math.radians(45.0))])
    ground = render_module._cast_on_ground(np.array([[1.0, 2.0, 3.0]]), sun)
    np.testing.assert_allclose(ground, [[1.0, -1.0]], atol=1e-12)  # as far back as it is high
    strip = render_module._strip(np.array([[0.0, 0.0], [0.0, 10.0]]), 0.2)
    np.testing.assert_allclose(np.sort(np.abs(strip[:, 0])), [0.1] * 4)


def test_mist_fades_the_far_ground_more_than_the_near():
    spec = straight_spec()
    misty = dataclasses.replace(
        spec, weather=WeatherSpec(fog_density=0.0, mist=0.03, mist_colour=(0.8, 0.8, 0.8))
    )
    clear = render(dataclasses.replace(spec, weather=WeatherSpec(fog_density=0.0)))
    out = render(misty)
    np.testing.assert_array_equal(clear.rail_mask, out.rail_mask)
    mist = np.array([0.8, 0.8, 0.8]) * 255
    gap_clear = np.abs(clear.image.astype(float) - mist).sum(axis=2)
    gap_mist = np.abs(out.image.astype(float) - mist).sum(axis=2)
    far = np.zeros((H, W), bool)
    far[int(0.2 * H) : int(0.3 * H)] = True
    near = np.zeros((H, W), bool)
    near[-8:] = True
    fade_far = 1 - gap_mist[far].mean() / gap_clear[far].mean()
    fade_near = 1 - gap_mist[near].mean() / gap_clear[near].mean()
    assert fade_far > fade_near + 0.2 and fade_near >= 0.0


def test_all_new_content_renders_deterministically():
    spec = sample_scene(11, width=W, height=H, style="heldout")
    spec = with_ground(
        spec,
        snow_cover=0.3,
        leaves=0.5,
        overgrowth=0.4,
        markings=RoadMarkings(lane_offsets_m=(3.0,), zebra_s_m=(15.0,)),
    )
    a = render(spec, window=(20, 40, 100, 90), out_size=(48, 30))
    b = render(spec, window=(20, 40, 100, 90), out_size=(48, 30))
    assert a.image.shape == (30, 48, 3) and a.image.dtype == np.uint8
    assert a.image.tobytes() == b.image.tobytes()
    assert a.rail_mask.tobytes() == b.rail_mask.tobytes()


def test_leaf_and_paving_textures():
    for name in ("leaves", "leaves_tone", "paving"):
        tex = texture(name)
        level = tex.levels[0]
        assert level.shape == (512, 512) and level.dtype == np.float32
        assert 0.0 <= level.min() and level.max() <= 1.0
        assert texture(name) is tex  # cached
    cover = texture("leaves").levels[0]
    assert 0.2 < cover.mean() < 0.8  # leaves and gaps
    # Leaves wrap around the tile edges (drawn at their wrapped positions): no seam.
    assert abs(cover[:, 0].mean() - cover[:, 256].mean()) < 0.15
