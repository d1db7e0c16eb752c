import json

import numpy as np
import pytest

from core.geometry.camera import Camera


def level_camera(**kw) -> Camera:
    base = dict(width=1920, height=1080, fx=1000.0, fy=1000.0, height_m=2.0, pitch_deg=0.0)
    base.update(kw)
    return Camera(**base)


def test_project_hand_computed_point():
    # Level camera 2 m above the rails, principal point (959.5, 539.5) (frame centre).
    # World point (1, 10, 0) in camera axes: x = X = 1, y = -(Z - 2) = 2, z = Y = 10, so
    # u = 1000 * 1 / 10 + 959.5 = 1059.5 and v = 1000 * 2 / 10 + 539.5 = 739.5; depth 10 m.
    cam = level_camera()
    uv, depth = cam.project(np.array([[1.0, 10.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [1059.5, 739.5], atol=1e-9)
    np.testing.assert_allclose(depth, [10.0])


def test_pitch_moves_horizon_up_by_f_tan_pitch():
    # Pitching down by atan(0.1) puts the horizon 1000 * 0.1 = 100 px above the centre row.
    cam = level_camera(pitch_deg=float(np.degrees(np.arctan(0.1))))
    assert cam.horizon_row() == pytest.approx(439.5, abs=1e-6)
    uv, _ = cam.project(np.array([[0.0, 1e7, 0.0]]))  # a point at the horizon
    assert uv[0, 1] == pytest.approx(439.5, abs=0.01)


def test_yaw_right_moves_straight_ahead_left_in_image():
    cam = level_camera(yaw_deg=5.0)
    uv, _ = cam.project(np.array([[0.0, 100.0, 2.0]]))
    assert uv[0, 0] == pytest.approx(959.5 - 1000 * np.tan(np.radians(5.0)), abs=1e-6)


def test_points_behind_camera_are_nan():
    uv, depth = level_camera().project(np.array([[0.0, -5.0, 0.0]]))
    assert np.isnan(uv).all() and depth[0] < 0


@pytest.mark.parametrize("k1", [0.0, -0.1, 0.05])
def test_ground_points_inverts_project(k1):
    cam = level_camera(pitch_deg=6.0, yaw_deg=1.0, roll_deg=0.7, k1=k1, k2=0.01, height_m=2.7)
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(-8, 8, 50), rng.uniform(5, 200, 50), np.zeros(50)], axis=1)
    uv, _ = cam.project(pts)
    back, valid = cam.ground_points(uv[:, 0], uv[:, 1])
    assert valid.all()
    np.testing.assert_allclose(back, pts, atol=1e-5 * 200)


def test_ground_points_sky_is_invalid():
    cam = level_camera(pitch_deg=2.0)
    pts, valid = cam.ground_points(np.array([959.5, 959.5]), np.array([10.0, 1000.0]))
    assert valid.tolist() == [False, True]
    assert np.isnan(pts[0]).all()


def test_json_round_trip():
    cam = level_camera(k1=-0.05, cx=950.25)
    again = Camera.from_json(json.loads(json.dumps(cam.to_json())))
    assert again == cam


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="focal"):
        Camera(fx=0.0)
    with pytest.raises(ValueError, match="unknown camera keys"):
        Camera.from_json({"fx": 1000.0, "zoom": 2})
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Camera().project(np.zeros((3, 2)))
