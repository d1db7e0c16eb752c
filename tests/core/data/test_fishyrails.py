import numpy as np
import pytest

from core.data.crops import PolylinePair
from core.data.fishyrails import (
    PasteConfig,
    candidate_positions,
    fishy_frame,
    motion_steps,
    paste_obstacle,
)
from core.world.obstacles import Obstacle, ObstacleBank


def _block(w=40, h=80, width_m=1.0):
    rgba = np.zeros((h + 10, w + 10, 4), np.uint8)
    rgba[5 : 5 + h, 5 : 5 + w] = (200, 50, 50, 255)
    return Obstacle(rgba, width_m, "block", "objects", "test")


def _scene(h=224, w=224):
    image = np.full((h, w, 3), 100, np.uint8)
    mask = np.zeros((h, w), np.uint8)
    mask[:, 56:168] = 1
    return image, mask


PLAIN = PasteConfig(
    x_offset=False,
    motion_blur=False,
    depth_blur=False,
    soft_edges=False,
    contact_shadow=0.0,
    noise_sigma=0.0,
    gamma_range=(1.0, 1.0),
    width_jitter=1.0,
)


def test_label_rule_alpha_over_001_is_obstacle():
    image, mask = _scene()
    p = paste_obstacle(
        image,
        mask,
        midpoint_xy=(112, 168),
        rail_distance_px=112,
        obstacle=_block(),
        rng=np.random.default_rng(0),
    )
    assert set(np.unique(p.label)) <= {0, 1, 2}
    np.testing.assert_array_equal(p.label == 2, p.alpha > 0.01)
    # Outside the obstacle the label is the rail mask.
    np.testing.assert_array_equal(p.label[p.alpha <= 0.01], mask[p.alpha <= 0.01])
    assert p.image.dtype == np.uint8 and p.image.shape == image.shape
    assert p.box == (
        int(np.nonzero(p.alpha > 0.01)[1].min()),
        int(np.nonzero(p.alpha > 0.01)[0].min()),
        int(np.nonzero(p.alpha > 0.01)[1].max()) + 1,
        int(np.nonzero(p.alpha > 0.01)[0].max()) + 1,
    )


def test_physical_width_and_foot_on_midpoint_row():
    image, mask = _scene()
    # d = 112 px over 1.5 m -> 74.7 px/m; a 1 m wide block is 74 px wide, standing on row 168.
    p = paste_obstacle(
        image,
        mask,
        midpoint_xy=(112, 168),
        rail_distance_px=112,
        obstacle=_block(),
        rng=np.random.default_rng(0),
        config=PLAIN,
    )
    ys, xs = np.nonzero(p.alpha > 0.5)
    assert abs((xs.max() - xs.min() + 1) - 74) <= 2
    assert abs(ys.max() + 1 - 168) <= 1
    assert abs((xs.min() + xs.max() + 1) / 2 - 112) <= 1.5
    assert p.size_px[0] == 74


def test_width_jitter_range():
    image, mask = _scene()
    widths = {
        paste_obstacle(
            image,
            mask,
            midpoint_xy=(112, 168),
            rail_distance_px=112,
            obstacle=_block(),
            rng=np.random.default_rng(s),
        ).size_px[0]
        for s in range(40)
    }
    assert min(widths) >= int(74.67 / 1.3) and max(widths) < int(74.67 * 1.3)
    assert len(widths) > 5


def test_deterministic_for_a_seed():
    image, mask = _scene()
    run = [
        paste_obstacle(
            image,
            mask,
            midpoint_xy=(112, 168),
            rail_distance_px=112,
            obstacle=_block(),
            rng=np.random.default_rng(s),
        ).image
        for s in (3, 3, 4)
    ]
    np.testing.assert_array_equal(run[0], run[1])
    assert not np.array_equal(run[0], run[2])


def test_object_sticking_out_is_clipped_and_outside_gives_no_box():
    image, mask = _scene()
    edge = paste_obstacle(
        image,
        mask,
        midpoint_xy=(220, 40),
        rail_distance_px=200,
        obstacle=_block(),
        rng=np.random.default_rng(0),
    )
    assert edge.box is not None and edge.box[2] <= 224 and edge.box[1] == 0
    gone = paste_obstacle(
        image,
        mask,
        midpoint_xy=(5000, 5000),
        rail_distance_px=50,
        obstacle=_block(),
        rng=np.random.default_rng(0),
        config=PLAIN,
    )
    assert gone.box is None and (gone.label <= 1).all()


def test_crop_geometry_controls_motion_blur():
    assert motion_steps(100, 1080, 60) == 1  # above mid-frame: no zoom blur
    assert motion_steps(0.8 * 1080, 1080, 60) == 50
    assert motion_steps(1070, 1080, 60) == 60  # capped
    image, mask = _scene()
    kwargs = dict(
        midpoint_xy=(112, 168),
        rail_distance_px=112,
        obstacle=_block(),
        frame_size=(1920, 1080),
        frame_scale=2.0,
    )
    far = paste_obstacle(image, mask, frame_offset=(860, 0), rng=np.random.default_rng(1), **kwargs)
    near = paste_obstacle(
        image, mask, frame_offset=(860, 830), rng=np.random.default_rng(1), **kwargs
    )
    # Same draws, but the low object is smeared outwards by the zoom blur: a larger label.
    assert far.size_px == near.size_px
    assert (near.alpha > 0.01).sum() > 1.15 * (far.alpha > 0.01).sum()


def test_bad_inputs():
    image, mask = _scene()
    with pytest.raises(ValueError, match="rail mask"):
        paste_obstacle(
            image,
            mask[:10],
            midpoint_xy=(1, 1),
            rail_distance_px=10,
            obstacle=_block(),
            rng=np.random.default_rng(0),
        )
    with pytest.raises(ValueError, match="rail distance"):
        paste_obstacle(
            image,
            mask,
            midpoint_xy=(1, 1),
            rail_distance_px=0,
            obstacle=_block(),
            rng=np.random.default_rng(0),
        )


def _frame_pairs():
    ys = np.arange(599, 300, -5, dtype=float)
    t = (ys - 300) / 299
    return [PolylinePair(np.stack([500 - 150 * t, ys], 1), np.stack([500 + 150 * t, ys], 1))]


def test_candidates_and_fishy_frame():
    pairs = _frame_pairs()
    cands = candidate_positions(pairs, (1000, 600))
    assert cands and all(c.rail_distance_px >= 50 for c in cands)
    assert all(abs(300 - c.y) < 300 - c.rail_distance_px for c in cands)
    image = np.full((600, 1000, 3), 90, np.uint8)
    mask = np.zeros((600, 1000), np.uint8)
    mask[300:, 350:650] = 1
    bank = ObstacleBank([_block(), _block(30, 30, 0.5)])
    result = fishy_frame(image, mask, pairs, bank, np.random.default_rng(0), n_obstacles=2)
    assert result is not None and len(result.pasted) == 2
    assert (result.label == 2).any()
    assert fishy_frame(image, mask, [], bank, np.random.default_rng(0)) is None
