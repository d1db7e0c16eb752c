"""Track centre lines in the ground plane, their rails and sleepers, and rail masks by projection.

A `Track` is only a centre-line polyline on the rail-top plane Z = 0 of the world frame described
in `core.geometry.camera` (X right, Y forward, metres). The camera pose is separate, so the same
code reprojects a map's centre line seen from any train pose.

Conventions:
    heading: degrees from +Y, positive towards +X (turning right).
    curvature: 1 / radius in 1/m, positive turns right (heading increases with arc length).
    lateral offset d: signed distance from the centre line, positive to the right.
    gauge: distance between the inner faces of the rail heads (standard gauge 1.435 m).

Rail mask convention (seed §1.1, RailSem19 ids 12/17/18/3): rail heads plus everything between
them, i.e. |d| <= gauge / 2 + rail head width.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.geometry.camera import Camera

STANDARD_GAUGE_M = 1.435
# Points nearer than this (along the optical axis) are dropped before projecting: they lie far
# below the bottom of any frame and their projections are numerically wild.
NEAR_CLIP_M = 0.5
# `rail_mask` fills a grid this many times finer (odd, so output pixel centres are fine ones).
SUPERSAMPLE = 3
# Distorted quad edges are drawn straight while they bow less than BOW_PX off straight (frame
# px); longer ones are cut into pieces of STEP_PX.
BOW_PX = 0.1
STEP_PX = 8.0


@dataclass(frozen=True, slots=True)
class Segment:
    """One piece of centre line with curvature varying linearly along it.

    straight: curvature_start = curvature_end = 0; arc: both 1 / radius; transition (a clothoid,
    the easement between a straight and an arc): different start and end curvature.

    Attributes:
        length_m: arc length, metres (> 0).
        curvature_start: 1/m at the start; positive turns right.
        curvature_end: 1/m at the end.
    """

    length_m: float
    curvature_start: float = 0.0
    curvature_end: float = 0.0

    def __post_init__(self) -> None:
        if not self.length_m > 0:
            raise ValueError(f"segment length_m must be > 0, got {self.length_m}")
        for value in (self.curvature_start, self.curvature_end):
            if abs(value) > 0.2:
                raise ValueError(f"curvature {value} 1/m is tighter than a 5 m radius; not a track")

    @classmethod
    def straight(cls, length_m: float) -> Segment:
        return cls(length_m, 0.0, 0.0)

    @classmethod
    def arc(cls, length_m: float, radius_m: float) -> Segment:
        """Constant-radius curve; positive radius turns right, negative left."""
        if radius_m == 0:
            raise ValueError("arc radius_m must be non-zero (use a straight)")
        return cls(length_m, 1.0 / radius_m, 1.0 / radius_m)

    @classmethod
    def transition(cls, length_m: float, curvature_start: float, curvature_end: float) -> Segment:
        return cls(length_m, curvature_start, curvature_end)

    def to_json(self) -> dict:
        return {
            "length_m": self.length_m,
            "curvature_start": self.curvature_start,
            "curvature_end": self.curvature_end,
        }


def integrate_segments(
    segments: Sequence[Segment],
    start_xy: tuple[float, float] = (0.0, 0.0),
    start_heading_deg: float = 0.0,
    step_m: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate heading and position along segments at a uniform arc-length step.

    Returns:
        xy: (N, 2) float64 centre line, metres, every `step_m` (the last step may be shorter).
        heading: (N,) float64 heading in radians at each point.
    """
    if not segments:
        raise ValueError("a track needs at least one segment")
    if not step_m > 0:
        raise ValueError(f"step_m must be > 0, got {step_m}")
    total = float(sum(seg.length_m for seg in segments))
    s = np.append(np.arange(0.0, total, step_m), total)
    # Curvature as a piecewise-linear function of s (a jump between segments is allowed, so each
    # segment's first knot sits a hair after the previous segment's last); heading is its integral.
    knots_s: list[float] = []
    knots_k: list[float] = []
    acc = 0.0
    for seg in segments:
        knots_s += [acc + (1e-9 if knots_s else 0.0), acc + seg.length_m]
        knots_k += [seg.curvature_start, seg.curvature_end]
        acc += seg.length_m
    knots_s_arr, knots_k_arr = np.array(knots_s), np.array(knots_k)
    fine = np.union1d(s, knots_s_arr)
    kappa = np.interp(fine, knots_s_arr, knots_k_arr)
    heading_fine = math.radians(start_heading_deg) + np.concatenate(
        [[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(fine))]
    )
    # Position: trapezoid on the unit tangent (error ~ kappa^2 step^3, far below a millimetre).
    tx, ty = np.sin(heading_fine), np.cos(heading_fine)
    ds = np.diff(fine)
    x = start_xy[0] + np.concatenate([[0.0], np.cumsum(0.5 * (tx[1:] + tx[:-1]) * ds)])
    y = start_xy[1] + np.concatenate([[0.0], np.cumsum(0.5 * (ty[1:] + ty[:-1]) * ds)])
    pick = np.searchsorted(fine, s).clip(0, len(fine) - 1)
    return np.stack([x[pick], y[pick]], axis=1), heading_fine[pick]


@dataclass(frozen=True, slots=True, eq=False)
class Track:
    """A track: centre line on the rail-top plane plus its cross-section dimensions.

    Attributes:
        centreline_xy: (N, 2) float64 metres, near -> far, N >= 2, no repeated points.
        gauge_m: distance between the inner faces of the rail heads (standard 1.435 m).
        rail_head_m: rail head width (0.07 m for UIC 60 / 54E1-like rails).
        sleeper_spacing_m: sleeper centre-to-centre distance along the track.
        sleeper_length_m: sleeper length across the track.
    """

    centreline_xy: np.ndarray
    gauge_m: float = STANDARD_GAUGE_M
    rail_head_m: float = 0.07
    sleeper_spacing_m: float = 0.6
    sleeper_length_m: float = 2.6

    def __post_init__(self) -> None:
        xy = np.asarray(self.centreline_xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
            raise ValueError(f"centreline_xy must have shape (N >= 2, 2), got {xy.shape}")
        if not np.isfinite(xy).all():
            raise ValueError("centreline_xy holds NaN or inf")
        if (np.linalg.norm(np.diff(xy, axis=0), axis=1) <= 1e-9).any():
            raise ValueError("centreline_xy repeats a point; remove consecutive duplicates")
        if not (0.3 < self.gauge_m < 3.0 and 0.0 < self.rail_head_m < 0.3):
            raise ValueError(f"implausible gauge {self.gauge_m} m / rail head {self.rail_head_m} m")
        if not (self.sleeper_spacing_m > 0 and self.sleeper_length_m > 0):
            raise ValueError("sleeper spacing and length must be > 0")
        object.__setattr__(self, "centreline_xy", xy)

    @classmethod
    def from_segments(
        cls,
        segments: Sequence[Segment],
        *,
        start_xy: tuple[float, float] = (0.0, 0.0),
        start_heading_deg: float = 0.0,
        step_m: float = 0.5,
        **dimensions: float,
    ) -> Track:
        """Build from straights, arcs and transitions; `dimensions` are the other fields."""
        xy, _ = integrate_segments(segments, start_xy, start_heading_deg, step_m)
        # A segment shorter than the float resolution (e.g. a zero-length transition) lands on
        # the previous sample; drop such repeats rather than reject the whole track.
        keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
        return cls(xy[keep], **dimensions)

    @classmethod
    def from_polyline(
        cls, points_xy: np.ndarray, *, resample_step_m: float | None = 0.5, **dimensions: float
    ) -> Track:
        """Build from a polyline (for example a map centre line), optionally resampled evenly."""
        xy = np.asarray(points_xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
            raise ValueError(f"points_xy must have shape (N >= 2, 2), got {xy.shape}")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
        xy = xy[keep]
        if resample_step_m is not None and len(xy) >= 2:
            xy = resample_polyline(xy, resample_step_m)
        return cls(xy, **dimensions)

    # ---- intrinsic quantities -------------------------------------------------------------
    @property
    def arc_length(self) -> np.ndarray:
        """(N,) cumulative arc length in metres, starting at 0."""
        steps = np.linalg.norm(np.diff(self.centreline_xy, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    @property
    def length_m(self) -> float:
        return float(self.arc_length[-1])

    @property
    def tangents(self) -> np.ndarray:
        """(N, 2) unit tangents (central differences, one-sided at the ends)."""
        xy = self.centreline_xy
        tangent = np.gradient(xy, axis=0)
        return tangent / np.linalg.norm(tangent, axis=1, keepdims=True)

    @property
    def normals(self) -> np.ndarray:
        """(N, 2) unit normals pointing right of the direction of travel."""
        t = self.tangents
        return np.stack([t[:, 1], -t[:, 0]], axis=1)

    def offset_line(self, lateral_m: float) -> np.ndarray:
        """(N, 2) curve at signed lateral offset `lateral_m` (positive right)."""
        return self.centreline_xy + lateral_m * self.normals

    def offset(self, lateral_m: float) -> Track:
        """A parallel track `lateral_m` to the right (negative: left), same dimensions."""
        return Track(
            self.offset_line(lateral_m),
            gauge_m=self.gauge_m,
            rail_head_m=self.rail_head_m,
            sleeper_spacing_m=self.sleeper_spacing_m,
            sleeper_length_m=self.sleeper_length_m,
        )

    @property
    def rail_centre_offset_m(self) -> float:
        """Lateral distance from the centre line to the middle of each rail head."""
        return self.gauge_m / 2.0 + self.rail_head_m / 2.0

    @property
    def outer_edge_offset_m(self) -> float:
        """Lateral distance from the centre line to the outer edge of each rail head (mask edge)."""
        return self.gauge_m / 2.0 + self.rail_head_m

    def rail_lines(self) -> tuple[np.ndarray, np.ndarray]:
        """Left and right rail-head centre lines, each (N, 2) metres."""
        half = self.rail_centre_offset_m
        return self.offset_line(-half), self.offset_line(half)

    def sleeper_positions(self, phase_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Sleeper centres every `sleeper_spacing_m` from arc length `phase_m`.

        Returns:
            centres: (M, 2) metres; tangents: (M, 2) unit track directions at the sleepers.
        """
        s = self.arc_length
        positions = np.arange(phase_m % self.sleeper_spacing_m, s[-1], self.sleeper_spacing_m)
        centres = np.stack([np.interp(positions, s, self.centreline_xy[:, i]) for i in (0, 1)], 1)
        t = self.tangents
        tangents = np.stack([np.interp(positions, s, t[:, i]) for i in (0, 1)], 1)
        tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
        return centres, tangents

    def to_json(self) -> dict:
        return {
            "centreline_xy": np.round(self.centreline_xy, 4).tolist(),
            "gauge_m": self.gauge_m,
            "rail_head_m": self.rail_head_m,
            "sleeper_spacing_m": self.sleeper_spacing_m,
            "sleeper_length_m": self.sleeper_length_m,
        }

    @classmethod
    def from_json(cls, record: dict) -> Track:
        record = dict(record)
        xy = np.asarray(record.pop("centreline_xy"), dtype=np.float64)
        return cls(xy, **record)


def resample_polyline(points_xy: np.ndarray, step_m: float) -> np.ndarray:
    """Resample a polyline at a uniform arc-length step (the end point is kept)."""
    if not step_m > 0:
        raise ValueError(f"step_m must be > 0, got {step_m}")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_xy, axis=0), axis=1))])
    grid = np.append(np.arange(0.0, s[-1], step_m), s[-1])
    if len(grid) >= 2 and grid[-1] - grid[-2] < 1e-6:
        grid = grid[:-1]
    return np.stack([np.interp(grid, s, points_xy[:, i]) for i in (0, 1)], axis=1)


def _to_ground(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


def rail_mask(
    camera: Camera, tracks: Sequence[Track], shape: tuple[int, int] | None = None
) -> np.ndarray:
    """Rasterise the rail mask of tracks seen by a camera (seed convention, see module docstring).

    Each track's band |d| <= gauge/2 + rail head is cut into quads between consecutive centre-line
    samples. The quads are clipped in camera space to what the frame can see (`_view_planes`:
    the near plane, the frame edges and, with barrel distortion, the radius up to which the
    distortion is monotonic; beyond it the polynomial folds far-off points back into the frame),
    projected with distortion (long edges subdivided so they follow its curvature) and filled one
    by one (pixel centres inside, 1/16 px vertex precision; `cv2.fillPoly` on several polygons at
    once would XOR their overlaps away). Nothing occludes the band here; `core.world.render`
    removes pixels hidden by objects.

    Args:
        camera: the camera (its width/height define the frame).
        tracks: any number of tracks (none gives an all-zero mask).
        shape: (H, W) of the output; default (camera.height, camera.width). A different shape
            scales the frame to it.

    Returns:
        (H, W) uint8 in {0, 1}.
    """
    import cv2

    height, width = (camera.height, camera.width) if shape is None else shape
    if height < 1 or width < 1:
        raise ValueError(f"shape must be positive, got {shape}")
    if not tracks:
        return np.zeros((height, width), np.uint8)
    # cv2 also fills pixels its edges only touch, so a sub-pixel far track would come out a
    # pixel wide. Filling a 3x finer grid and keeping the sample at each output pixel's centre
    # turns that into a pixel-centre test (as the renderer's) with 1/6 px slack.
    fine = np.zeros((SUPERSAMPLE * height, SUPERSAMPLE * width), np.uint8)
    planes = _view_planes(camera)
    rotation, centre = camera.rotation, camera.centre_world
    scale = np.array([width / camera.width, height / camera.height])
    step_px = STEP_PX if (camera.k1 or camera.k2) else np.inf

    def to_pixels(points_cam: np.ndarray) -> np.ndarray:
        """(..., 3) camera points in view -> (..., 2) int32 fine px << 4."""
        x, y = camera.distort(
            points_cam[..., 0] / points_cam[..., 2], points_cam[..., 1] / points_cam[..., 2]
        )
        cx, cy = camera.principal_point
        uv = np.stack([camera.fx * x + cx, camera.fy * y + cy], axis=-1)
        # Output pixel centres sit at frame coordinates (i + 0.5) / scale - 0.5; output pixel i is
        # fine pixel SUPERSAMPLE * i + SUPERSAMPLE // 2.
        out = (uv + 0.5) * scale - 0.5
        return np.round((SUPERSAMPLE * out + SUPERSAMPLE // 2) * 16).astype(np.int32)

    for track in tracks:
        half = track.outer_edge_offset_m
        left, right = track.offset_line(-half), track.offset_line(half)
        corners = np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=1)  # (Q, 4, 2)
        ground = np.concatenate([corners, np.zeros(corners.shape[:2] + (1,))], axis=2)
        cam = (ground - centre) @ rotation.T  # (Q, 4, 3)
        side = cam @ planes[:, :3].T + planes[:, 3]  # (Q, 4, P)
        culled = (side < 0).all(axis=1).any(axis=1)  # every corner outside one plane
        # Quads wholly in view with short edges go straight to the filler; the rest are clipped.
        simple = (side >= 0).all(axis=(1, 2)) & ~_bent_edges(cam, camera, BOW_PX)
        for quad in to_pixels(cam[simple]):
            cv2.fillConvexPoly(fine, quad, 1, lineType=cv2.LINE_8, shift=4)
        for quad in cam[~culled & ~simple]:
            polygon = _clip_polygon(quad, planes)
            if len(polygon) < 3:
                continue
            polygon = _subdivide(polygon, camera, step_px)
            cv2.fillPoly(fine, [to_pixels(polygon)], 1, lineType=cv2.LINE_8, shift=4)
    middle = SUPERSAMPLE // 2
    return np.ascontiguousarray(fine[middle::SUPERSAMPLE, middle::SUPERSAMPLE])


def _monotonic_radius(k1: float, k2: float) -> float:
    """Largest undistorted radius up to which r (1 + k1 r^2 + k2 r^4) still grows (inf: always)."""
    # d/dr = 1 + 3 k1 s + 5 k2 s^2 with s = r^2; its smallest positive root ends the good range.
    if k2 == 0.0:
        return math.sqrt(-1.0 / (3.0 * k1)) if k1 < 0 else math.inf
    roots = np.roots([5.0 * k2, 3.0 * k1, 1.0])
    positive = [r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0]
    return math.sqrt(min(positive)) if positive else math.inf


def _view_planes(camera: Camera, margin_px: float = 2.0, num_sides: int = 32) -> np.ndarray:
    """(P, 4) half-spaces a x + b y + c z + d >= 0 in camera coordinates that hold the view.

    The near plane z >= NEAR_CLIP_M, the box of the undistorted frame (grown by `margin_px`, so
    clipped edges fall outside the frame), and, where the distortion stops being monotonic, a
    `num_sides`-gon inscribed in that radius.
    """
    cx, cy = camera.principal_point
    n = 64
    us = np.linspace(-0.5 - margin_px, camera.width - 0.5 + margin_px, n)
    vs = np.linspace(-0.5 - margin_px, camera.height - 0.5 + margin_px, n)
    u = np.concatenate([us, np.full(n, us[-1]), us[::-1], np.full(n, us[0])])
    v = np.concatenate([np.full(n, vs[0]), vs, np.full(n, vs[-1]), vs[::-1]])
    xd, yd = (u - cx) / camera.fx, (v - cy) / camera.fy
    limit = 0.99 * _monotonic_radius(camera.k1, camera.k2)
    x, y = camera.undistort(xd, yd)
    back_x, back_y = camera.distort(x, y)
    # Border pixels beyond the largest distorted radius have no ray: bound them by the limit.
    bad = (np.abs(back_x - xd) + np.abs(back_y - yd) > 1e-6) | (np.hypot(x, y) > limit)
    if bad.any() and math.isfinite(limit):
        radius = np.hypot(xd[bad], yd[bad])
        x[bad], y[bad] = xd[bad] / radius * limit, yd[bad] / radius * limit
    x0, x1, y0, y1 = x.min(), x.max(), y.min(), y.max()
    planes = [
        (0.0, 0.0, 1.0, -NEAR_CLIP_M),
        (1.0, 0.0, -x0, 0.0),
        (-1.0, 0.0, x1, 0.0),
        (0.0, 1.0, -y0, 0.0),
        (0.0, -1.0, y1, 0.0),
    ]
    if math.isfinite(limit):
        apothem = limit * math.cos(math.pi / num_sides)
        for angle in np.arange(num_sides) * 2.0 * math.pi / num_sides:
            planes.append((-math.cos(angle), -math.sin(angle), apothem, 0.0))
    return np.array(planes)


def _bent_edges(quads_cam: np.ndarray, camera: Camera, tolerance_px: float) -> np.ndarray:
    """(Q,) bool: quads (Q, 4, 3) whose distorted edges bow more than `tolerance_px` off straight.

    The test point is the projection of each edge's midpoint in space (it lies on the edge's
    image, not necessarily at its middle); its distance from the chord bounds the error of a
    straight edge. Quads with a corner behind the camera count as bent.
    """
    if camera.k1 == 0.0 and camera.k2 == 0.0:
        return np.zeros(len(quads_cam), bool)
    focal = np.array([camera.fx, camera.fy])

    def image(points: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(points[..., 2] > 0, points[..., 2], np.nan)
            x, y = camera.distort(points[..., 0] / z, points[..., 1] / z)
        return np.stack([x, y], axis=-1) * focal

    ends = image(quads_cam)  # (Q, 4, 2)
    mids = image(0.5 * (quads_cam + np.roll(quads_cam, -1, axis=1)))
    chord = np.roll(ends, -1, axis=1) - ends
    offset = mids - ends
    cross = np.abs(chord[..., 0] * offset[..., 1] - chord[..., 1] * offset[..., 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        bow = cross / np.linalg.norm(chord, axis=-1)
    bow = np.where(np.linalg.norm(chord, axis=-1) > 1e-9, bow, 0.0)
    # NaN (a corner behind the camera) compares False, so such quads count as bent.
    return ~(bow <= tolerance_px).all(axis=1)


def _clip_polygon(polygon: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex (K, 3) polygon inside every half-space."""
    for plane in planes:
        if len(polygon) == 0:
            break
        side = polygon @ plane[:3] + plane[3]
        keep = side >= 0
        if keep.all():
            continue
        out = []
        for i in range(len(polygon)):
            j = (i + 1) % len(polygon)
            if keep[i]:
                out.append(polygon[i])
            if keep[i] != keep[j]:
                t = side[i] / (side[i] - side[j])
                out.append(polygon[i] + t * (polygon[j] - polygon[i]))
        polygon = np.array(out) if out else np.zeros((0, 3))
    return polygon


def _subdivide(polygon: np.ndarray, camera: Camera, step_px: float) -> np.ndarray:
    """Insert points along edges of a (K, 3) camera-space polygon so no piece exceeds `step_px`.

    Interpolating in camera space keeps the new points on the edge (a straight line in space);
    their spacing in the image is uneven, which does not matter here.
    """
    if not math.isfinite(step_px):
        return polygon
    xy = polygon[:, :2] / polygon[:, 2:3] * np.array([camera.fx, camera.fy])
    nxt = np.roll(polygon, -1, axis=0)
    pieces = np.maximum(1, np.ceil(np.linalg.norm(xy - np.roll(xy, -1, axis=0), axis=1) / step_px))
    # Points evenly spaced in the image along a projected segment are not evenly spaced in space,
    # but any spacing will do: the points stay on the edge.
    out = [
        polygon[i] + np.linspace(0.0, 1.0, int(k), endpoint=False)[:, None] * (nxt[i] - polygon[i])
        for i, k in enumerate(pieces)
    ]
    return np.concatenate(out, axis=0)


def project_rail_pair(
    camera: Camera,
    track: Track,
    *,
    min_gauge_px: float = 2.0,
    occlusion: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Project a track's left and right rail-head centre lines into the image.

    Only the visible part is kept: of the runs of points in front of the camera with both rails
    inside the frame and at least `min_gauge_px` apart, the longest; from it, points hidden by
    `occlusion` (when given) are dropped.

    Args:
        camera: the camera.
        track: the track.
        min_gauge_px: drop far points where the projected rails are closer than this.
        occlusion: optional (camera.height, camera.width) bool, True where something hides the
            ground.

    Returns:
        left, right: (N, 2) float64 image points (x, y) in frame px, near -> far, paired
        point by point; both (0, 2) when nothing is visible.
    """
    left_xy, right_xy = track.rail_lines()
    uv_l, depth_l = camera.project(_to_ground(left_xy))
    uv_r, depth_r = camera.project(_to_ground(right_xy))
    w, h = camera.width, camera.height
    with np.errstate(invalid="ignore"):
        inside = (
            (depth_l > NEAR_CLIP_M)
            & (depth_r > NEAR_CLIP_M)
            & (uv_l[:, 0] >= -0.5)
            & (uv_l[:, 0] <= w - 0.5)
            & (uv_l[:, 1] >= -0.5)
            & (uv_l[:, 1] <= h - 0.5)
            & (uv_r[:, 0] >= -0.5)
            & (uv_r[:, 0] <= w - 0.5)
            & (uv_r[:, 1] >= -0.5)
            & (uv_r[:, 1] <= h - 0.5)
        )
        inside &= np.linalg.norm(uv_l - uv_r, axis=1) >= min_gauge_px
    run = _longest_run(inside)
    if run is None:
        empty = np.zeros((0, 2))
        return empty, empty.copy()
    start, stop = run
    keep = np.zeros(len(inside), bool)
    keep[start:stop] = True
    if occlusion is not None:
        # Occluded points are dropped without splitting the polyline: a mast or pier in front
        # hides a few points, the rails go on behind it (as RailSem19 annotates them).
        if occlusion.shape != (h, w):
            raise ValueError(f"occlusion must have shape {(h, w)}, got {occlusion.shape}")
        for uv in (uv_l, uv_r):
            cols = np.clip(np.round(np.nan_to_num(uv[:, 0])), 0, w - 1).astype(int)
            rows = np.clip(np.round(np.nan_to_num(uv[:, 1])), 0, h - 1).astype(int)
            keep &= ~occlusion[rows, cols]
    if keep.sum() < 2:
        empty = np.zeros((0, 2))
        return empty, empty.copy()
    return uv_l[keep].copy(), uv_r[keep].copy()


def _longest_run(flags: np.ndarray) -> tuple[int, int] | None:
    """(start, stop) of the longest run of True values with at least 2 elements."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    starts, stops = edges[::2], edges[1::2]
    if len(starts) == 0:
        return None
    best = int(np.argmax(stops - starts))
    if stops[best] - starts[best] < 2:
        return None
    return int(starts[best]), int(stops[best])
