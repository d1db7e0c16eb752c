"""Track maps: centre lines from a map, seen from a train pose, as `Track`s and rail masks.

A map holds centre-line polylines either in local metres (CSV, a metric map frame) or in WGS84
longitude/latitude (GeoJSON). A pose says where the train stands on it and where it heads:

    local map:      `Pose(x_m, y_m, heading_deg)`, heading clockwise from the map's +y axis
                    (towards +x), so a map with x east and y north reads like a compass;
    geographic map: `GeoPose(lat_deg, lon_deg, heading_deg)`, heading clockwise from true north.

`lines_in_camera_frame` turns the map into the camera's world frame (`core.geometry.camera`:
X right, Y forward, metres, the camera above the origin). Geographic maps go through an azimuthal
equidistant projection centred at the pose (pyproj, no grids, offline): distances and azimuths
from the pose are exact, and over the few kilometres a camera sees the distortion elsewhere is
far below a centimetre. `tracks_ahead` keeps the part of each line the train can see, resamples
it and builds `Track`s; `reproject` rasterises them with `rail_mask`.

File formats:
    CSV: a header with ``x_m,y_m`` (or ``x,y``); other columns are ignored except an optional
        ``line`` column, whose value splits the rows into several lines. ``#`` starts a comment.
    GeoJSON (RFC 7946): LineString, MultiLineString, Feature, FeatureCollection or
        GeometryCollection; coordinates are ``[lon, lat]`` (an altitude is ignored); other
        geometries (points, polygons) are skipped.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.geometry.camera import Camera
from core.geometry.track import STANDARD_GAUGE_M, Segment, Track, rail_mask
from core.io.images import read_named_source

CSV_SUFFIXES = (".csv",)
GEOJSON_SUFFIXES = (".geojson", ".json")

# How much of a line `tracks_ahead` keeps: from BEHIND_M behind the train to RANGE_M ahead
# (beyond ~2 km a track is a fraction of a pixel wide even on a long lens).
BEHIND_M = 10.0
RANGE_M = 2000.0
# A line passing closer than this to the train is the train's own or a parallel track: only the
# part ahead of the closest point is kept. Farther lines keep RANGE_M either way from it.
NEAR_M = 10.0


@dataclass(frozen=True, slots=True)
class Pose:
    """The train on a local map: position in map metres, heading clockwise from the map's +y."""

    x_m: float
    y_m: float
    heading_deg: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.x_m, self.y_m, self.heading_deg)):
            raise ValueError(f"pose values must be finite, got {self}")


@dataclass(frozen=True, slots=True)
class GeoPose:
    """The train on a geographic map: WGS84 latitude, longitude, heading clockwise from north."""

    lat_deg: float
    lon_deg: float
    heading_deg: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.heading_deg)):
            raise ValueError(f"pose values must be finite, got {self}")
        if not -90.0 < self.lat_deg < 90.0:
            raise ValueError(f"latitude must lie in (-90, 90) degrees, got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"longitude must lie in [-180, 180] degrees, got {self.lon_deg}")


@dataclass(frozen=True, slots=True, eq=False)
class TrackMap:
    """Centre lines of the tracks on a map.

    Attributes:
        lines: polylines, each (N >= 2, 2) float64 with no repeated consecutive points:
            (x_m, y_m) in local metres, or (lon, lat) in degrees when `geographic`.
        geographic: WGS84 longitude/latitude (GeoJSON) instead of local metres.
    """

    lines: tuple[np.ndarray, ...]
    geographic: bool = False

    def __post_init__(self) -> None:
        if not self.lines:
            raise ValueError("a track map needs at least one line")
        clean = []
        for i, line in enumerate(self.lines):
            xy = np.asarray(line, dtype=np.float64)
            if xy.ndim != 2 or xy.shape[1] != 2:
                raise ValueError(f"line {i} must have shape (N, 2), got {xy.shape}")
            if not np.isfinite(xy).all():
                raise ValueError(f"line {i} holds NaN or inf")
            xy = _drop_repeats(xy)
            if len(xy) < 2:
                raise ValueError(f"line {i} needs at least 2 distinct points")
            if self.geographic:
                lon, lat = xy[:, 0], xy[:, 1]
                if (np.abs(lat) >= 90.0).any() or (np.abs(lon) > 180.0).any():
                    raise ValueError(
                        f"line {i}: coordinates must be [lon, lat] in degrees (GeoJSON order); "
                        f"got lon {lon.min():.4f}..{lon.max():.4f}, lat {lat.min():.4f}.."
                        f"{lat.max():.4f}"
                    )
            clean.append(xy)
        object.__setattr__(self, "lines", tuple(clean))

    @classmethod
    def straight(cls, length_m: float = RANGE_M) -> TrackMap:
        """A local map of one straight track from the origin along +y (pose: `Pose(0, 0, 0)`)."""
        return cls((Track.from_segments([Segment.straight(length_m)]).centreline_xy,))

    @classmethod
    def curve(cls, radius_m: float, length_m: float = 500.0, straight_m: float = 20.0) -> TrackMap:
        """A local map: `straight_m` straight from the origin along +y, then an arc.

        Args:
            radius_m: arc radius; positive turns right, negative left (|radius| >= 5 m).
            length_m: arc length.
            straight_m: straight before the arc (0 for none).
        """
        segments = [Segment.straight(straight_m)] if straight_m > 0 else []
        segments.append(Segment.arc(length_m, radius_m))
        return cls((Track.from_segments(segments).centreline_xy,))

    def default_pose(self) -> Pose | GeoPose:
        """At the first point of the first line, heading along it."""
        (x0, y0), (x1, y1) = self.lines[0][:2]
        if self.geographic:
            from pyproj import Geod

            azimuth, _, _ = Geod(ellps="WGS84").inv(x0, y0, x1, y1)
            return GeoPose(float(y0), float(x0), float(azimuth % 360.0))
        return Pose(float(x0), float(y0), math.degrees(math.atan2(x1 - x0, y1 - y0)) % 360.0)


# ---- reading ------------------------------------------------------------------------------------


def read_track_map(source: str | os.PathLike | bytes, *, name: str | None = None) -> TrackMap:
    """Read a CSV (local metres) or GeoJSON (lon/lat) track map; formats in the module docstring.

    Args:
        source: a path, or the file's bytes (an upload); bytes need `name` for the format.
        name: file name whose suffix selects the format (default: the path's own name).

    Raises:
        FileNotFoundError: no such file.
        ValueError: unknown format, missing columns, bad numbers, no line in the file; the
            message names the file (and the row for CSV).
    """
    data, name = read_named_source(source, name, "track map")
    suffix = Path(name).suffix.lower()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(f"{name}: not a UTF-8 text file ({err.reason})") from None
    try:
        if suffix in CSV_SUFFIXES:
            return TrackMap(_csv_lines(text), geographic=False)
        if suffix in GEOJSON_SUFFIXES:
            return TrackMap(_geojson_lines(text), geographic=True)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None
    raise ValueError(
        f"{name}: unknown track map format {suffix or '(no suffix)'!r}; use .csv (x_m,y_m in "
        f"metres) or .geojson / .json (lon/lat LineStrings)"
    )


def _csv_lines(text: str) -> tuple[np.ndarray, ...]:
    rows = [
        line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ValueError("empty CSV")
    reader = csv.reader(io.StringIO("\n".join(rows)))
    header = [cell.strip().lower() for cell in next(reader)]
    for x_name, y_name in (("x_m", "y_m"), ("x", "y")):
        if x_name in header and y_name in header:
            ix, iy = header.index(x_name), header.index(y_name)
            break
    else:
        raise ValueError(f"the CSV header needs columns x_m,y_m (or x,y); got {','.join(header)}")
    i_line = header.index("line") if "line" in header else None
    lines: dict[str, list[tuple[float, float]]] = {}
    for number, row in enumerate(reader, start=2):
        try:
            x, y = float(row[ix]), float(row[iy])
        except (IndexError, ValueError):
            raise ValueError(
                f"row {number}: expected numbers in {x_name},{y_name}, got {row}"
            ) from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"row {number}: coordinates must be finite, got {x}, {y}")
        key = row[i_line].strip() if i_line is not None and i_line < len(row) else ""
        lines.setdefault(key, []).append((x, y))
    if not lines:
        raise ValueError("the CSV has a header but no points")
    return tuple(np.array(points) for points in lines.values())


def _geojson_lines(text: str) -> tuple[np.ndarray, ...]:
    try:
        record = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"not valid JSON ({err})") from None
    crs = record.get("crs") if isinstance(record, dict) else None
    if crs is not None:
        crs_name = (
            str((crs.get("properties") or {}).get("name", "")) if isinstance(crs, dict) else ""
        )
        if not any(tag in crs_name.upper() for tag in ("CRS84", "4326")):
            raise ValueError(f"only WGS84 lon/lat GeoJSON is supported (RFC 7946), got crs {crs}")
    lines: list[np.ndarray] = []
    skipped: list[str] = []
    _collect_lines(record, lines, skipped)
    if not lines:
        found = f" (found only {', '.join(sorted(set(skipped)))})" if skipped else ""
        raise ValueError(f"no LineString or MultiLineString in the GeoJSON{found}")
    return tuple(lines)


def _collect_lines(node: Any, lines: list[np.ndarray], skipped: list[str]) -> None:
    if not isinstance(node, dict) or "type" not in node:
        raise ValueError(f"expected a GeoJSON object with a 'type', got {str(node)[:80]}")
    kind = node["type"]
    if kind == "FeatureCollection":
        for feature in _list(node, "features"):
            _collect_lines(feature, lines, skipped)
    elif kind == "Feature":
        if node.get("geometry") is not None:
            _collect_lines(node["geometry"], lines, skipped)
    elif kind == "GeometryCollection":
        for geometry in _list(node, "geometries"):
            _collect_lines(geometry, lines, skipped)
    elif kind == "LineString":
        lines.append(_positions(_list(node, "coordinates")))
    elif kind == "MultiLineString":
        lines.extend(_positions(part) for part in _list(node, "coordinates"))
    elif kind in ("Point", "MultiPoint", "Polygon", "MultiPolygon"):
        skipped.append(kind)
    else:
        raise ValueError(f"unknown GeoJSON type {kind!r}")


def _list(node: dict, key: str) -> list:
    value = node.get(key)
    if not isinstance(value, list):
        raise ValueError(f"{node.get('type')}: '{key}' must be a list")
    return value


def _positions(coordinates: Any) -> np.ndarray:
    try:
        points = np.array([[float(p[0]), float(p[1])] for p in coordinates], dtype=np.float64)
    except (TypeError, ValueError, IndexError):
        raise ValueError(
            f"LineString coordinates must be [lon, lat] pairs, got {str(coordinates)[:80]}"
        ) from None
    if len(points) < 2:
        raise ValueError("a LineString needs at least 2 positions")
    return points


def parse_pose(text: str, *, geographic: bool) -> Pose | GeoPose:
    """Parse ``LAT,LON,HEADING`` (geographic maps) or ``X,Y,HEADING`` (local maps).

    Raises:
        ValueError: not three numbers, or out of range.
    """
    expected = "LAT,LON,HEADING_DEG" if geographic else "X_M,Y_M,HEADING_DEG"
    try:
        a, b, heading = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(
            f"pose must be {expected} (heading clockwise from "
            f"{'north' if geographic else 'the map +y axis'}), got {text!r}"
        ) from None
    return GeoPose(a, b, heading) if geographic else Pose(a, b, heading)


# ---- map -> camera frame ------------------------------------------------------------------------


def lines_in_camera_frame(track_map: TrackMap, pose: Pose | GeoPose) -> list[np.ndarray]:
    """The map's lines in the camera's world frame (X right, Y forward, metres; train at 0).

    Returns:
        One (N, 2) float64 array per map line, in the map's order.

    Raises:
        ValueError: a geographic map with a local `Pose`, or the other way round.
    """
    if track_map.geographic != isinstance(pose, GeoPose):
        want = "GeoPose (LAT,LON,HEADING)" if track_map.geographic else "Pose (X,Y,HEADING)"
        raise ValueError(
            f"this {'geographic' if track_map.geographic else 'local'} map needs a {want}"
        )
    if isinstance(pose, GeoPose):
        from pyproj import CRS, Transformer

        local = CRS.from_proj4(
            f"+proj=aeqd +lat_0={pose.lat_deg!r} +lon_0={pose.lon_deg!r} +datum=WGS84 "
            "+units=m +no_defs"
        )
        to_local = Transformer.from_crs(CRS.from_epsg(4326), local, always_xy=True)
        east_north = [
            np.stack(to_local.transform(line[:, 0], line[:, 1]), axis=1) for line in track_map.lines
        ]
        origin = np.zeros(2)
    else:
        east_north = list(track_map.lines)
        origin = np.array([pose.x_m, pose.y_m])
    heading = math.radians(pose.heading_deg)
    forward = np.array([math.sin(heading), math.cos(heading)])
    right = np.array([math.cos(heading), -math.sin(heading)])
    return [np.stack([(xy - origin) @ right, (xy - origin) @ forward], axis=1) for xy in east_north]


def tracks_ahead(
    track_map: TrackMap,
    pose: Pose | GeoPose,
    *,
    gauge_m: float = STANDARD_GAUGE_M,
    rail_head_m: float = 0.07,
    step_m: float = 0.5,
    behind_m: float = BEHIND_M,
    range_m: float = RANGE_M,
    near_m: float = NEAR_M,
) -> tuple[Track, ...]:
    """The map's tracks the train can see, as `Track`s in the camera's world frame.

    Each line is cut around its closest point to the train. A line passing within `near_m` (the
    train's own track, a parallel one) is turned to run the way the train heads and kept from
    `behind_m` behind that point to `range_m` ahead of it; a farther line keeps `range_m` each
    way. The kept parts are resampled every `step_m` along their length. Parts behind the camera
    are left to `rail_mask`, which clips them.

    Args:
        track_map: the map.
        pose: `Pose` for a local map, `GeoPose` for a geographic one.
        gauge_m: distance between the inner rail faces (standard 1.435 m).
        rail_head_m: rail head width.
        step_m: resampling step along the line, metres.
        behind_m: metres kept behind the closest point of a near line.
        range_m: metres kept ahead (either way for a far line).
        near_m: lines closer than this count as near.

    Returns:
        One `Track` per line with something left (may be empty).
    """
    tracks = []
    for xy in lines_in_camera_frame(track_map, pose):
        distance, s_closest, tangent = _closest_point(xy)
        length = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
        if distance <= near_m:
            if tangent[1] < 0:  # the line runs against the train's heading
                xy, s_closest = xy[::-1], length - s_closest
            start, stop = s_closest - behind_m, s_closest + range_m
        else:
            start, stop = s_closest - range_m, s_closest + range_m
        part = _resample_between(xy, max(start, 0.0), min(stop, length), step_m)
        if part is not None:
            tracks.append(Track(part, gauge_m=gauge_m, rail_head_m=rail_head_m))
    return tuple(tracks)


def reproject(
    camera: Camera, tracks: Sequence[Track], size: tuple[int, int] | None = None
) -> np.ndarray:
    """The rail mask of `tracks` seen by `camera`: (h, w) uint8 {0, 1}.

    Args:
        camera: the camera (its own width/height define the frame).
        tracks: tracks in the camera's world frame (`tracks_ahead`).
        size: (w, h) of the mask; default the camera's frame size (another size scales it).
    """
    shape = None if size is None else (int(size[1]), int(size[0]))
    return rail_mask(camera, tracks, shape)


def reproject_map(
    camera: Camera,
    track_map: TrackMap,
    pose: Pose | GeoPose,
    size: tuple[int, int] | None = None,
    *,
    gauge_m: float = STANDARD_GAUGE_M,
    rail_head_m: float = 0.07,
) -> np.ndarray:
    """`tracks_ahead` then `reproject`: the map's rail mask from `pose`, (h, w) uint8 {0, 1}."""
    tracks = tracks_ahead(track_map, pose, gauge_m=gauge_m, rail_head_m=rail_head_m)
    return reproject(camera, tracks, size)


def _drop_repeats(xy: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
    return xy[keep]


def _closest_point(xy: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Distance from the origin to polyline `xy`, the arc length there, and the unit tangent."""
    a, b = xy[:-1], xy[1:]
    seg = b - a
    seg_len = np.linalg.norm(seg, axis=1)
    t = np.clip(-np.einsum("ij,ij->i", a, seg) / seg_len**2, 0.0, 1.0)
    foot = a + t[:, None] * seg
    dist = np.linalg.norm(foot, axis=1)
    i = int(np.argmin(dist))
    s = float(np.sum(seg_len[:i]) + t[i] * seg_len[i])
    return float(dist[i]), s, seg[i] / seg_len[i]


def _resample_between(
    xy: np.ndarray, start: float, stop: float, step_m: float
) -> np.ndarray | None:
    """Points every `step_m` of arc length from `start` to `stop` (both kept); None if < 2."""
    if not step_m > 0:
        raise ValueError(f"step_m must be > 0, got {step_m}")
    if stop - start < 1e-6:
        return None
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    grid = np.arange(start, stop, step_m)
    if stop - grid[-1] > 1e-6:
        grid = np.append(grid, stop)
    if len(grid) < 2:
        return None
    return np.stack([np.interp(grid, s, xy[:, i]) for i in (0, 1)], axis=1)
