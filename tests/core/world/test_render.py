import dataclasses

import numpy as np
import pytest

from core.geometry.camera import Camera
from core.geometry.track import Segment, rail_mask
from core.world.render import rail_pairs, render
from core.world.scene import (
    Bridge,
    LightingSpec,
    SceneSpec,
    SensorSpec,
    SkySpec,
    TrackSpec,
    build_tracks,
    sample_scene,
)

W, H = 640, 360


def simple_spec(objects=(), **camera_kw) -> SceneSpec:
    """A straight track under a level-ish camera, clear sky, no degradations."""
    cam = dict(width=W, height=H, fx=600.0, fy=600.0, height_m=2.5, pitch_deg=5.0)
    cam.update(camera_kw)
    track = TrackSpec(role="main", segments=(Segment.straight(1500.0),))
    return SceneSpec(
        seed=0,
        width=W,
        height=H,
        camera=Camera(**cam),
        tracks=(track,),
        sky=SkySpec(cloud_cover=0.0, hill_height_deg=0.0, treeline_height_deg=0.0),
        lighting=LightingSpec(),
        sensor=SensorSpec(vignette=0.0, defocus_px=0.0, noise_sigma=0.0, shot_noise=0.0),
        objects=tuple(objects),
    )


def test_output_types_and_mask_values():
    out = render(simple_spec())
    assert out.image.shape == (H, W, 3) and out.image.dtype == np.uint8
    assert out.rail_mask.shape == (H, W) and out.rail_mask.dtype == np.uint8
    assert set(np.unique(out.rail_mask)) == {0, 1}
    assert out.depth_m.dtype == np.float32
    assert np.isinf(out.depth_m[0]).all()  # the top row is sky
    assert np.isfinite(out.depth_m[-1]).all()


def test_mask_matches_geometry_projection():
    # The renderer tests pixel centres against |d| <= gauge/2 + head; the geometry module fills
    # projected polygons. They must agree up to boundary pixels.
    spec = simple_spec()
    rendered = render(spec, effects=False).rail_mask.astype(bool)
    projected = rail_mask(spec.camera, build_tracks(spec)).astype(bool)
    iou = (rendered & projected).sum() / (rendered | projected).sum()
    assert iou > 0.95
    # Between the rails near the bottom is rail; far to the side is not.
    assert rendered[H - 5, W // 2] and not rendered[H - 5, 5]


def test_rails_are_brighter_than_ballast():
    spec = simple_spec()
    out = render(spec, effects=False)
    left, right = rail_pairs(spec)[0].left, rail_pairs(spec)[0].right
    row = H - 40
    k = np.argmin(np.abs(left[:, 1] - row))
    grey = out.image[row].astype(float).mean(axis=1)
    rail_values = [grey[int(round(left[k, 0]))], grey[int(round(right[k, 0]))]]
    assert min(rail_values) > np.median(grey) + 20


def test_no_track_means_empty_mask():
    spec = sample_scene(3, width=320, height=180, with_track=False)
    out = render(spec)
    assert out.rail_mask.sum() == 0
    assert rail_pairs(spec) == []


def test_render_is_deterministic_and_seeds_differ():
    a = render(sample_scene(7, width=320, height=180))
    b = render(sample_scene(7, width=320, height=180))
    c = render(sample_scene(8, width=320, height=180))
    assert a.image.tobytes() == b.image.tobytes()
    assert a.rail_mask.tobytes() == b.rail_mask.tobytes()
    assert a.image.tobytes() != c.image.tobytes()


@pytest.mark.parametrize("seed", [1, 4])
def test_window_matches_full_frame(seed):
    spec = sample_scene(seed, width=W, height=H)
    # Per-pixel sensor noise is drawn per render; switch it off to compare the rest.
    spec = dataclasses.replace(
        spec, sensor=dataclasses.replace(spec.sensor, noise_sigma=0.0, shot_noise=0.0)
    )
    full = render(spec)
    x0, y0 = 250, 200
    crop = render(spec, window=(x0, y0, x0 + 112, y0 + 112))
    region = (slice(y0, y0 + 112), slice(x0, x0 + 112))
    mismatch = (crop.rail_mask != full.rail_mask[region]).mean()
    assert mismatch < 0.002
    diff = np.abs(crop.image.astype(int) - full.image[region].astype(int)).mean()
    assert diff < 2.0  # JPEG block alignment and blur borders only
    clean_full = render(spec, effects=False)
    clean_crop = render(spec, window=(x0, y0, x0 + 112, y0 + 112), effects=False)
    assert np.abs(clean_crop.image.astype(int) - clean_full.image[region].astype(int)).max() <= 3


def test_window_resampling_out_size():
    spec = simple_spec()
    out = render(spec, window=(200, 200, 440, 360), out_size=(120, 80))
    assert out.image.shape == (80, 120, 3) and out.rail_mask.shape == (80, 120)
    full = render(spec, effects=False).rail_mask[200:360, 200:440]
    assert out.rail_mask.mean() == pytest.approx(full.mean(), abs=0.02)


def test_bridge_pier_in_front_removes_mask():
    # A pier standing on the track centre at 20 m hides the rails behind it.
    spec = simple_spec([Bridge(s_m=28.0, clearance_m=6.0, half_span_m=30.0, pier_lateral_m=0.3)])
    out = render(spec, effects=False)
    clear = render(simple_spec(), effects=False)
    assert out.rail_mask.sum() < clear.rail_mask.sum()
    pairs = rail_pairs(spec)
    assert len(pairs[0].left) < len(rail_pairs(simple_spec())[0].left)


def test_rail_pairs_main_flag_and_order():
    spec = sample_scene(1)
    pairs = rail_pairs(spec)
    assert sum(p.is_main for p in pairs) == 1
    main = next(p for p in pairs if p.is_main)
    assert main.left.shape == main.right.shape and main.left.shape[1] == 2
    assert main.left[0, 1] > main.left[-1, 1]  # near (bottom) -> far (up)
    assert (main.left[:, 0] < main.right[:, 0]).mean() > 0.9


def test_bad_window_raises():
    spec = simple_spec()
    with pytest.raises(ValueError, match="x1 > x0"):
        render(spec, window=(10, 10, 5, 20))
    with pytest.raises(ValueError, match="out_size"):
        render(spec, out_size=(0, 10))


def test_stone_texture_is_tileable_cellular_and_cached():
    from core.world.textures import texture

    stones = texture("stones")
    assert texture("stones") is stones  # computed once per process
    tile = stones.levels[0]
    assert tile.shape == (512, 512) and tile.dtype == np.float32
    assert 0.0 <= tile.min() and tile.max() <= 1.0
    # Dark crevices and lit tops: a wide spread of values, not fine uniform noise.
    assert np.percentile(tile, 90) - np.percentile(tile, 10) > 0.35
    # Tileable: the jump across the wrap-around seam is no larger than inside the tile.
    seam = np.abs(tile[:, 0] - tile[:, -1]).mean()
    inside = np.abs(np.diff(tile, axis=1)).mean()
    assert seam < 2.0 * inside
    # ~39 stones per side -> ~13 px per stone: neighbouring texels are strongly correlated.
    shifted = np.corrcoef(tile[:, :-2].ravel(), tile[:, 2:].ravel())[0, 1]
    assert shifted > 0.5
    tone = texture("stones_tone").levels[0]
    assert tone.shape == (512, 512) and 0.0 <= tone.min() and tone.max() <= 1.0


def test_neutral_stone_removes_magenta_and_keeps_brightness():
    from core.world.render import _neutral_stone

    pinkish = _neutral_stone((0.60, 0.50, 0.58))
    assert abs(float(pinkish.mean()) - 0.56) < 0.01
    # Green no longer below both red and blue (the magenta signature).
    assert not (pinkish[1] < pinkish[0] - 0.005 and pinkish[1] < pinkish[2] - 0.005)
    brown = _neutral_stone((0.64, 0.56, 0.46))
    assert brown[0] > brown[1] > brown[2]  # a warm palette stays warm
    grey = _neutral_stone((0.5, 0.5, 0.5))
    assert np.allclose(grey, 0.5, atol=1e-6)


def test_white_balance_keeps_ground_light_neutral_under_blue_sky_and_warm_sun():
    from core.world.render import _lighting, _world

    spec = simple_spec()
    blue_sky = SkySpec(
        zenith=(0.25, 0.45, 0.95), cloud_cover=0.0, hill_height_deg=0.0, treeline_height_deg=0.0
    )
    warm_sun = dataclasses.replace(spec.lighting, sun_colour=(1.0, 0.8, 0.6))
    spec = dataclasses.replace(spec, sky=blue_sky, lighting=warm_sun)
    light = _lighting(spec, _world(spec))
    raw_ambient = spec.lighting.ambient * (0.8 + 0.2 * np.array(blue_sky.zenith) / 0.55)
    white = light["ambient_rgb"] + light["sun_rgb"] * light["sun_flat"]
    # The camera's white balance leaves a much weaker cast on the ground illumination than the
    # blue fill alone would give (a residual tint is kept on purpose).
    assert np.ptp(white) / white.mean() < 0.5 * np.ptp(raw_ambient) / raw_ambient.mean()


def test_densify_keeps_vertices_in_order_and_splits_long_edges():
    from core.world.render import _densify

    square = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [100.0, 10.0, 0.0], [0.0, 10.0, 0.0]])
    dense = _densify(square, 25.0)
    # 100 m edges -> 4 pieces, 10 m edges -> 1 piece; original corners kept, in order.
    assert len(dense) == 4 + 1 + 4 + 1
    assert np.array_equal(dense[[0, 4, 5, 9]], square)
    assert np.allclose(dense[1], [25.0, 0.0, 0.0])
    assert np.linalg.norm(np.diff(dense, axis=0), axis=1).max() <= 25.0 + 1e-9
