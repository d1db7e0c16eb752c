import numpy as np
import pytest

from core.geometry.camera import Camera
from core.geometry.track import Segment, Track, project_rail_pair, rail_mask


def level_camera() -> Camera:
    return Camera(width=1920, height=1080, fx=1000.0, fy=1000.0, height_m=2.0, pitch_deg=0.0)


def straight(length=200.0) -> Track:
    return Track.from_segments([Segment.straight(length)], start_xy=(0.0, 0.0))


def test_straight_rail_lines_and_projection():
    # Rail-head centres sit at +-(1.435 / 2 + 0.07 / 2) = +-0.7525 m. At Y = 10 m the level camera
    # (f = 1000 px, 2 m high) sees them at u = 959.5 -+ 1000 * 0.7525 / 10 = 884.25 / 1034.75,
    # row v = 539.5 + 1000 * 2 / 10 = 739.5.
    track = straight()
    left, right = track.rail_lines()
    np.testing.assert_allclose(left[:, 0], -0.7525)
    np.testing.assert_allclose(right[:, 0], 0.7525)
    uv_left, uv_right = project_rail_pair(level_camera(), track)
    at_10m = np.argmin(np.abs(left[:, 1] - 10.0))
    assert left[at_10m, 1] == pytest.approx(10.0)
    # project_rail_pair keeps only the visible part: find the same point by its row.
    k = np.argmin(np.abs(uv_left[:, 1] - 739.5))
    np.testing.assert_allclose(uv_left[k], [884.25, 739.5], atol=1e-6)
    np.testing.assert_allclose(uv_right[k], [1034.75, 739.5], atol=1e-6)
    assert (np.diff(uv_left[:, 1]) < 0).all()  # near -> far goes up the image


def test_rail_mask_is_rail_heads_plus_between():
    # At row 739 (Y ~ 10.03 m) the outer rail edges +-(0.7175 + 0.07) m project to
    # u = 959.5 -+ 78.55 -> columns 881 .. 1038.
    mask = rail_mask(level_camera(), [straight()])
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 1}
    row = np.flatnonzero(mask[739])
    assert abs(row[0] - 881) <= 1 and abs(row[-1] - 1038) <= 1
    assert len(row) == row[-1] - row[0] + 1  # between the rails is filled
    assert mask[:530].sum() == 0  # nothing above the horizon (row 539.5)


def test_rail_mask_without_tracks_is_zero_and_scales():
    cam = level_camera()
    assert rail_mask(cam, []).sum() == 0
    small = rail_mask(cam, [straight()], shape=(270, 480))
    full = rail_mask(cam, [straight()])
    assert small.shape == (270, 480)
    assert small.sum() == pytest.approx(full.sum() / 16, rel=0.05)


def test_curves_turn_the_expected_way():
    right_turn = Track.from_segments([Segment.straight(10), Segment.arc(100, 200.0)])
    left_turn = Track.from_segments([Segment.straight(10), Segment.arc(100, -200.0)])
    assert right_turn.centreline_xy[-1, 0] > 20 and left_turn.centreline_xy[-1, 0] < -20
    # A transition ramps curvature linearly, so it turns less than an arc of the end curvature.
    eased = Track.from_segments([Segment.transition(100, 0.0, 1 / 200.0)])
    assert 0 < eased.centreline_xy[-1, 0] < right_turn.centreline_xy[-1, 0]
    assert right_turn.length_m == pytest.approx(110.0, abs=0.05)


def test_offset_and_sleepers():
    track = straight(30.0)
    parallel = track.offset(4.2)
    np.testing.assert_allclose(parallel.centreline_xy[:, 0], 4.2)
    centres, tangents = track.sleeper_positions()
    assert len(centres) == 50  # every 0.6 m over 30 m
    np.testing.assert_allclose(np.diff(centres[:, 1]), 0.6, atol=1e-9)
    np.testing.assert_allclose(tangents, [[0.0, 1.0]] * 50, atol=1e-9)


def test_from_polyline_resamples_and_round_trips():
    track = Track.from_polyline(np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 10.0], [5.0, 20.0]]))
    steps = np.linalg.norm(np.diff(track.centreline_xy, axis=0), axis=1)
    assert steps.max() <= 0.5 + 1e-9
    again = Track.from_json(track.to_json())
    np.testing.assert_allclose(again.centreline_xy, track.centreline_xy, atol=1e-4)


def test_bad_tracks_raise():
    with pytest.raises(ValueError, match="shape"):
        Track(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="repeats"):
        Track(np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="length_m"):
        Segment.straight(0.0)


def ray_cast_mask(camera: Camera, offsets_x: list[float], half: float, y_range=(-10.0, 200.0)):
    """Pixel-centre truth for straight tracks along +Y at the given X offsets."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width]
    points, valid = camera.ground_points(u, v)
    with np.errstate(invalid="ignore"):
        near = (points[..., 1] >= y_range[0]) & (points[..., 1] <= y_range[1])
        hits = [np.abs(points[..., 0] - x) <= half for x in offsets_x]
    return valid & near & np.logical_or.reduce(hits)


def test_rail_mask_with_barrel_distortion_does_not_fold_side_tracks_into_the_frame():
    # A wide lens with strong barrel distortion: the polynomial folds points far off-axis back
    # into the frame, so a track beside the train projected naively lands in the middle.
    camera = Camera(width=480, height=270, fx=230.0, fy=230.0, k1=-0.12, height_m=2.0)
    tracks = [
        Track.from_segments([Segment.straight(210.0)], start_xy=(x, -10.0)) for x in (0.0, -4.0)
    ]
    mask = rail_mask(camera, tracks).astype(bool)
    truth = ray_cast_mask(camera, [0.0, -4.0], tracks[0].outer_edge_offset_m)
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.95
    assert (mask & ~truth).sum() < 0.05 * truth.sum()


def test_rail_mask_of_overlapping_tracks_is_their_union():
    # Two copies of a track (a switch's shared start) must not cancel out.
    one = rail_mask(level_camera(), [straight()])
    two = rail_mask(level_camera(), [straight(), straight()])
    np.testing.assert_array_equal(one, two)
    curve = Track.from_segments([Segment.straight(10), Segment.arc(100, 30.0)])
    assert rail_mask(level_camera(), [curve]).sum() > 0
