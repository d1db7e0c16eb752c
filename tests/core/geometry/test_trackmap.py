import json
import math

import numpy as np
import pytest

from core.geometry.camera import Camera
from core.geometry.track import Segment, Track
from core.geometry.trackmap import (
    GeoPose,
    Pose,
    TrackMap,
    lines_in_camera_frame,
    parse_pose,
    read_track_map,
    reproject,
    tracks_ahead,
)

LAT, LON = 47.3769, 8.5417  # Zurich main station, roughly


def geojson(*lines, kind="FeatureCollection") -> bytes:
    geometries = [{"type": "LineString", "coordinates": np.asarray(c).tolist()} for c in lines]
    if kind == "FeatureCollection":
        record = {
            "type": "FeatureCollection",
            "features": [{"type": "Feature", "properties": {}, "geometry": g} for g in geometries]
            + [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [LON, LAT]}}],
        }
    else:
        record = {"type": "MultiLineString", "coordinates": [g["coordinates"] for g in geometries]}
    return json.dumps(record).encode()


def in_camera_frame(points_lon_lat, heading_deg=0.0) -> np.ndarray:
    line = np.array([[LON, LAT], *points_lon_lat])
    track_map = TrackMap((line,), geographic=True)
    return lines_in_camera_frame(track_map, GeoPose(LAT, LON, heading_deg))[0][1:]


def test_geographic_points_against_hand_computed_offsets():
    # 0.001 deg of latitude is ~111.2 m (a meridian degree is 111.2 km at mid latitudes); 0.001 deg
    # of longitude is 111.32 m * cos(latitude) (75.4 m here; the ellipsoid makes it ~0.2 % more).
    north, east = in_camera_frame([[LON, LAT + 0.001], [LON + 0.001, LAT]])
    east_m = 111.32 * math.cos(math.radians(LAT))
    np.testing.assert_allclose(north, [0.0, 111.2], atol=0.15)
    assert east[0] == pytest.approx(east_m, rel=0.005) and abs(east[1]) < 0.01
    # Heading east: north is on the left (X < 0), east straight ahead.
    north, east = in_camera_frame([[LON, LAT + 0.001], [LON + 0.001, LAT]], heading_deg=90.0)
    np.testing.assert_allclose(north, [-111.2, 0.0], atol=0.15)
    assert east[1] == pytest.approx(east_m, rel=0.005) and abs(east[0]) < 0.01
    # Heading north-east: the north point is 45 deg to the left.
    (north,) = in_camera_frame([[LON, LAT + 0.001]], heading_deg=45.0)
    np.testing.assert_allclose(north, [-111.2 / math.sqrt(2), 111.2 / math.sqrt(2)], atol=0.15)


def test_local_pose_rotation_and_offset():
    track_map = TrackMap((np.array([[10.0, 20.0], [10.0, 30.0], [20.0, 20.0]]),))
    points = lines_in_camera_frame(track_map, Pose(10.0, 20.0, 90.0))[0]
    # Facing +x: +y of the map is on the left, +x ahead.
    np.testing.assert_allclose(points, [[0.0, 0.0], [-10.0, 0.0], [0.0, 10.0]], atol=1e-12)


def test_geojson_track_matches_the_same_track_in_local_metres_within_2px():
    # The same curved track as GeoJSON (lon/lat) and as CSV in UTM zone 32N metres, a different
    # projection with its own scale and grid north. Its heading is grid north plus the meridian
    # convergence, which the test takes from pyproj.
    from pyproj import CRS, Proj, Transformer

    utm = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True)
    x0, y0 = utm.transform(LON, LAT)
    heading_true = 30.0
    convergence = Proj("EPSG:32632").get_factors(LON, LAT).meridian_convergence
    segments = [Segment.straight(120.0), Segment.arc(600.0, -400.0), Segment.straight(300)]
    # Build the line in true-north metres around the pose, then express it in lon/lat and UTM.
    enu = Track.from_segments(segments, start_xy=(0.0, -50.0), step_m=5.0).centreline_xy
    turn = math.radians(heading_true)
    east = enu[:, 0] * math.cos(turn) + enu[:, 1] * math.sin(turn)
    north = -enu[:, 0] * math.sin(turn) + enu[:, 1] * math.cos(turn)
    aeqd = CRS.from_proj4(f"+proj=aeqd +lat_0={LAT} +lon_0={LON} +datum=WGS84 +units=m")
    lon, lat = Transformer.from_crs(aeqd, "EPSG:4326", always_xy=True).transform(east, north)
    ux, uy = utm.transform(lon, lat)
    csv_text = "x_m,y_m,gauge\n" + "".join(
        f"{a:.3f},{b:.3f},1.435\n" for a, b in zip(ux, uy, strict=True)
    )

    geo = read_track_map(geojson(np.stack([lon, lat], 1)), name="line.geojson")
    local = read_track_map(csv_text.encode(), name="line.csv")
    camera = Camera(width=1920, height=1080, fx=1900.0, fy=1900.0, height_m=2.6, pitch_deg=3.0)
    a = tracks_ahead(geo, GeoPose(LAT, LON, heading_true))
    b = tracks_ahead(local, Pose(x0, y0, heading_true - convergence))
    points_a, _ = camera.project(np.c_[a[0].centreline_xy, np.zeros(len(a[0].centreline_xy))])
    points_b, _ = camera.project(np.c_[b[0].centreline_xy, np.zeros(len(b[0].centreline_xy))])
    seen = np.isfinite(points_a).all(1) & (np.abs(points_a - [960, 540]) < [960, 540]).all(1)
    assert seen.sum() > 500
    # Distance from each visible point of one to the other's image polyline.
    start, stop = points_b[:-1], points_b[1:]
    finite = np.isfinite(start).all(1) & np.isfinite(stop).all(1)
    start, stop = start[finite], stop[finite]
    p = points_a[seen][:, None, :]
    seg = stop - start
    t = np.clip(((p - start) * seg).sum(-1) / (seg**2).sum(-1), 0, 1)
    distance = np.linalg.norm(p - (start + t[..., None] * seg), axis=-1).min(axis=1)
    assert distance.max() < 2.0, distance.max()
    masks = reproject(camera, a, (480, 270)), reproject(camera, b, (480, 270))
    assert (masks[0] & masks[1]).sum() / (masks[0] | masks[1]).sum() > 0.97


def test_tracks_ahead_cuts_reverses_and_keeps_far_lines():
    # Own track drawn from far ahead back to behind the train, a far crossing line, a short stub.
    own = np.array([[0.0, 500.0], [0.0, -200.0]])
    crossing = np.array([[-300.0, 80.0], [300.0, 80.0]])
    track_map = TrackMap((own, crossing))
    tracks = tracks_ahead(track_map, Pose(0.0, 0.0, 0.0), gauge_m=1.0, rail_head_m=0.05)
    first, second = (t.centreline_xy for t in tracks)
    np.testing.assert_allclose(first[0], [0.0, -10.0], atol=1e-9)  # BEHIND_M behind the pose
    np.testing.assert_allclose(first[-1], [0.0, 500.0], atol=1e-9)
    assert np.diff(first[:, 1]).min() > 0 and np.diff(first[:, 1]).max() <= 0.5 + 1e-9
    assert second[:, 0].min() == pytest.approx(-300.0) and second[:, 0].max() == pytest.approx(300)
    assert tracks[0].gauge_m == 1.0 and tracks[0].rail_head_m == 0.05
    mask = reproject(Camera(), tracks, (480, 270))
    assert mask.shape == (270, 480) and mask[-1, 240] == 1 and mask[:100].sum() == 0


def test_generated_maps_and_default_pose():
    curve = TrackMap.curve(300.0, length_m=200.0)
    assert curve.default_pose() == Pose(0.0, 0.0, 0.0)
    assert curve.lines[0][-1, 0] > 50  # a right turn
    straight = tracks_ahead(TrackMap.straight(100.0), Pose(0.0, 0.0, 0.0))
    np.testing.assert_allclose(straight[0].centreline_xy[:, 0], 0.0, atol=1e-9)
    geo = read_track_map(geojson([[LON, LAT], [LON + 0.001, LAT]], kind="multi"), name="m.json")
    pose = geo.default_pose()
    assert isinstance(pose, GeoPose) and pose.heading_deg == pytest.approx(90.0, abs=0.01)


def test_csv_lines_column_comments_and_errors():
    text = "# exported\nline,X,Y\na,0,0\na,0,10\nb,4,0\nb,4,10\n"
    track_map = read_track_map(text.encode(), name="map.csv")
    assert len(track_map.lines) == 2 and not track_map.geographic
    np.testing.assert_allclose(track_map.lines[1], [[4, 0], [4, 10]])
    with pytest.raises(ValueError, match="map.csv: the CSV header needs columns x_m,y_m"):
        read_track_map(b"east,north\n0,0\n", name="map.csv")
    with pytest.raises(ValueError, match="row 3: expected numbers"):
        read_track_map(b"x_m,y_m\n0,0\n1,abc\n", name="map.csv")
    with pytest.raises(ValueError, match="at least 2 distinct points"):
        read_track_map(b"x_m,y_m\n1,1\n1,1\n", name="map.csv")


def test_geojson_errors():
    with pytest.raises(ValueError, match=r"no LineString .* \(found only Point\)"):
        read_track_map(b'{"type": "Point", "coordinates": [8, 47]}', name="a.geojson")
    with pytest.raises(ValueError, match=r"\[lon, lat\] in degrees"):
        read_track_map(geojson([[47.0, 95.0], [47.0, 96.0]]), name="a.geojson")
    with pytest.raises(ValueError, match="unknown GeoJSON type 'Line'"):
        read_track_map(b'{"type": "Line", "coordinates": []}', name="a.geojson")
    with pytest.raises(ValueError, match="only WGS84"):
        read_track_map(
            b'{"type": "LineString", "coordinates": [[0, 0], [1, 1]], '
            b'"crs": {"type": "name", "properties": {"name": "EPSG:2056"}}}',
            name="a.geojson",
        )
    with pytest.raises(ValueError, match="unknown track map format '.kml'"):
        read_track_map(b"<kml/>", name="a.kml")
    with pytest.raises(ValueError, match="needs a Pose"):
        lines_in_camera_frame(TrackMap.straight(), GeoPose(LAT, LON, 0.0))


def test_parse_pose():
    assert parse_pose("47.1, 8.2, 270", geographic=True) == GeoPose(47.1, 8.2, 270.0)
    assert parse_pose("1,2,3", geographic=False) == Pose(1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="LAT,LON,HEADING_DEG"):
        parse_pose("47.1,8.2", geographic=True)
    with pytest.raises(ValueError, match="latitude must lie"):
        parse_pose("97.1,8.2,0", geographic=True)
