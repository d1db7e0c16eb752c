"""Render a SceneSpec: image, exact rail mask and depth, for the whole frame or any window of it.

Technique (all on one CPU core):
1. Every output pixel centre is mapped to frame coordinates and its ray intersected with the
   rail-top plane Z = 0 (inverse perspective). Rays that miss it see the sky and distant hills.
2. For each track, ground points get track-local coordinates: arc length s and signed lateral
   offset d, by a Y -> s table and two Newton steps on the tangent of an evenly resampled centre
   line. A point counts as "on" a track only when the step converged, so no stray rail appears.
3. Shading is done in world space: ballast and surroundings from world-space textures filtered by
   the pixel footprint (mip levels), sleepers and rails as box-filtered (analytically
   anti-aliased) bands in (s, d), so the far field neither aliases nor needs supersampling.
4. Vertical things (masts, platforms, bridges, tunnels, trees, fences, buildings) are planar
   polygons projected into the output grid and composited far to near with anti-aliased edges;
   pixels they cover leave the rail mask. Standing on the ground, they always hide the ground they
   cover, so drawing them last is exact. Their shadows are ground polygons projected the same way.
5. The rail mask is 1 where a pixel centre lies on a rail head or between the rails of any track
   (|d| <= gauge / 2 + rail head) and no object covers it: the same s, d as the shading.
6. Effects (fog, tone, blur, vignetting, rain, noise, JPEG) run in frame coordinates, on a window
   padded by the blur radius, so a window matches the same region of a full render up to
   per-pixel noise and JPEG block alignment.

Depth is the distance along the optical axis in metres (inf for sky).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from core.geometry.camera import Camera
from core.geometry.track import Track, project_rail_pair
from core.world import effects as fx
from core.world.scene import (
    Bridge,
    Building,
    Bush,
    Fence,
    Mast,
    Platform,
    Pole,
    SceneSpec,
    TrackSpec,
    TreeLine,
    Tunnel,
    build_tracks,
    main_track_frame,
)
from core.world.textures import MipTexture, noise_1d, texture

GROUND_FAR_M = 60_000.0  # rays hitting the plane beyond this count as horizon haze
HILL_DEPTH_M = 4000.0
TREELINE_DEPTH_M = 1500.0
RAIL_HEIGHT_M = 0.17  # rail top to sleeper top, for the visible rail side
SLEEPER_FACE_M = 0.09  # visible height of a sleeper's near face above the crib ballast


@dataclass(frozen=True, slots=True, eq=False)
class Rendered:
    """A rendered frame or window.

    Attributes:
        image: (h, w, 3) uint8 RGB.
        rail_mask: (h, w) uint8 {0, 1}; 1 = rail head or between the rails of a track, visible.
        depth_m: (h, w) float32 distance along the optical axis, metres; inf for sky.
    """

    image: np.ndarray
    rail_mask: np.ndarray
    depth_m: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class RailPair:
    """RailSem19-style polyline pair of one track in frame coordinates, near -> far.

    Attributes:
        left, right: (N, 2) float64 (x, y) px of the left and right rail-head centre lines.
        is_main: True for the track the camera is on.
    """

    left: np.ndarray
    right: np.ndarray
    is_main: bool


# ---- small maths ------------------------------------------------------------------------------
def _smoothstep(lo: float | np.ndarray, hi: float | np.ndarray, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _interval_coverage(x: np.ndarray, width: np.ndarray, lo, hi) -> np.ndarray:
    """Fraction of the pixel footprint [x - width/2, x + width/2] inside [lo, hi]."""
    half = 0.5 * width
    covered = np.minimum(x + half, hi) - np.maximum(x - half, lo)
    return np.clip(covered / width, 0.0, 1.0)


def _periodic_coverage(x: np.ndarray, width: np.ndarray, period: float, lo, hi) -> np.ndarray:
    """Box-filtered coverage of bands [lo, hi] + k * period (0 <= lo < hi <= period)."""

    def integral(t: np.ndarray) -> np.ndarray:
        cycles = np.floor(t / period)
        rest = t - cycles * period
        return cycles * (hi - lo) + np.clip(rest - lo, 0.0, hi - lo)

    half = 0.5 * width
    return np.clip((integral(x + half) - integral(x - half)) / width, 0.0, 1.0)


def _lerp(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    return a + (b - a) * w[:, None]


def _ramp(dark, light, value: np.ndarray) -> np.ndarray:
    dark = np.asarray(dark, np.float32)
    light = np.asarray(light, np.float32)
    return dark + (light - dark) * value[:, None]


# ---- output grid ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class _Grid:
    """Output sampling: pixel (i, j) of the padded grid sits at frame (u, v) below."""

    x0: float
    y0: float
    sx: float  # output px per frame px
    sy: float
    width: int  # padded
    height: int
    margin: int

    def frame_coords(self) -> tuple[np.ndarray, np.ndarray]:
        j = np.arange(self.width, dtype=np.float64) - self.margin
        i = np.arange(self.height, dtype=np.float64) - self.margin
        u = self.x0 - 0.5 + (j + 0.5) / self.sx
        v = self.y0 - 0.5 + (i + 0.5) / self.sy
        return np.broadcast_to(u[None, :], (self.height, self.width)), np.broadcast_to(
            v[:, None], (self.height, self.width)
        )

    def to_grid(self, uv: np.ndarray) -> np.ndarray:
        """Frame px (N, 2) -> padded-grid px (N, 2) (pixel centres at integers)."""
        out = np.empty_like(uv)
        out[:, 0] = (uv[:, 0] - self.x0 + 0.5) * self.sx - 0.5 + self.margin
        out[:, 1] = (uv[:, 1] - self.y0 + 0.5) * self.sy - 0.5 + self.margin
        return out


# ---- tracks -----------------------------------------------------------------------------------
class _TrackField:
    """Fast track-local coordinates (s, d) of ground points for one track."""

    STEP_M = 0.25

    def __init__(self, track: Track, spec: TrackSpec) -> None:
        self.track = track
        self.spec = spec
        s = track.arc_length
        grid = np.arange(0.0, s[-1], self.STEP_M)
        cx = np.interp(grid, s, track.centreline_xy[:, 0])
        cy = np.interp(grid, s, track.centreline_xy[:, 1])
        tx, ty = np.gradient(cx), np.gradient(cy)
        norm = np.hypot(tx, ty)
        self.table = np.stack([cx, cy, tx / norm, ty / norm], axis=1).astype(np.float32)
        self.length_m = float(grid[-1])
        self.half_outer = track.outer_edge_offset_m
        dy = np.diff(cy)
        self.y_monotone = bool((dy > 0.15 * self.STEP_M).all())
        if self.y_monotone:
            self.y_start = float(cy[0])
            self.y_step = 0.5
            ys = np.arange(cy[0], cy[-1], self.y_step)
            self.s_of_y = np.interp(ys, cy, grid)
        else:
            from scipy.spatial import cKDTree

            self.kdtree = cKDTree(np.stack([cx, cy], axis=1))

    def local(self, x: np.ndarray, y: np.ndarray) -> dict[str, np.ndarray]:
        """Track coordinates of ground points (x, y), each (N,) float.

        Returns:
            dict with s, d (metres), ok (converged and within the track's length), tx, ty (unit
            tangent at the foot point) and dcam (the camera's lateral offset at that s).
        """
        n = len(self.table)
        if self.y_monotone:
            pos = (y - self.y_start) / self.y_step
            idx = np.clip(np.rint(pos), 0, len(self.s_of_y) - 1).astype(np.int64)
            s = self.s_of_y[idx]
        else:
            _, nearest = self.kdtree.query(np.stack([x, y], axis=1))
            s = nearest * self.STEP_M
        x = x.astype(np.float32, copy=False)
        y = y.astype(np.float32, copy=False)
        s = s.astype(np.float32, copy=False)
        step = np.float32(self.STEP_M)
        for _ in range(3):
            i = np.clip(np.rint(s / step), 0, n - 1).astype(np.int32)
            row = self.table[i]
            px = x - row[:, 0]
            py = y - row[:, 1]
            along = px * row[:, 2] + py * row[:, 3]
            s = i * step + np.clip(along, -40.0, 40.0)
        d = px * row[:, 3] - py * row[:, 2]
        ok = (np.abs(along) < 0.75 * self.STEP_M + 1e-3) & (s >= 0.0) & (s <= self.length_m)
        dcam = -row[:, 0] * row[:, 3] + row[:, 1] * row[:, 2]
        return {"s": s, "d": d, "ok": ok, "tx": row[:, 2], "ty": row[:, 3], "dcam": dcam}

    def derived(self, parent_local: dict[str, np.ndarray], offset_m: float) -> dict:
        """Coordinates for a parallel track from its parent's: same normals, shifted d.

        Exact for an offset curve (its foot points share the parent's normals).
        """
        local = dict(parent_local)
        local["d"] = parent_local["d"] - np.float32(offset_m)
        local["dcam"] = parent_local["dcam"] - np.float32(offset_m)
        return local


# ---- objects ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True, eq=False)
class _Prim:
    """A planar polygon in world space, with material and draw order."""

    vertices: np.ndarray  # (K, 3)
    colour: tuple[float, float, float]
    material: str
    normal: np.ndarray  # (3,) unit, facing the camera side
    axes: tuple[np.ndarray, np.ndarray, np.ndarray]  # origin, e1, e2 (plane coordinates, metres)
    holes: tuple[np.ndarray, ...] = ()
    key: float = 0.0  # painter's order: larger = farther = drawn first
    seed: int = 0


@dataclass(frozen=True, slots=True, eq=False)
class _Wire:
    points: np.ndarray  # (N, 3)
    colour: tuple[float, float, float]
    alpha: float


class _Placer:
    """Maps main-track coordinates (s, lateral, z) to world points."""

    def __init__(self, track: Track) -> None:
        self.s = track.arc_length
        self.xy = track.centreline_xy
        self.n = track.normals
        self.t = track.tangents

    def points(self, s, lateral, z) -> np.ndarray:
        s, lateral, z = np.broadcast_arrays(
            np.asarray(s, np.float64), np.asarray(lateral, np.float64), np.asarray(z, np.float64)
        )
        s = s.ravel()
        base = np.stack([np.interp(s, self.s, self.xy[:, k]) for k in (0, 1)], axis=1)
        normal = np.stack([np.interp(s, self.s, self.n[:, k]) for k in (0, 1)], axis=1)
        xy = base + lateral.ravel()[:, None] * normal
        return np.concatenate([xy, z.ravel()[:, None]], axis=1)

    def frame_at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangent and right normal (3-vectors, Z = 0) at arc length s."""
        t = np.array([np.interp(s, self.s, self.t[:, 0]), np.interp(s, self.s, self.t[:, 1]), 0.0])
        t /= np.linalg.norm(t)
        return t, np.array([t[1], -t[0], 0.0])


def _plane_prim(
    vertices: np.ndarray,
    colour,
    material: str,
    camera_centre: np.ndarray,
    *,
    holes: tuple[np.ndarray, ...] = (),
    key_bias: float = 0.0,
    seed: int = 0,
    up_axis: np.ndarray | None = None,
) -> _Prim:
    v = np.asarray(vertices, np.float64)
    centroid = v.mean(axis=0)
    # Newell's method: robust normal of a planar polygon.
    normal = np.cross(v, np.roll(v, -1, axis=0)).sum(axis=0)
    norm = np.linalg.norm(normal)
    normal = normal / norm if norm > 1e-12 else np.array([0.0, -1.0, 0.0])
    if np.dot(normal, camera_centre - centroid) < 0:
        normal = -normal
    if abs(normal[2]) > 0.9:  # horizontal: e1 along the first edge, e2 across
        e1 = v[1] - v[0]
        e1 = e1 / max(np.linalg.norm(e1), 1e-12)
        e2 = np.cross(normal, e1)
    else:
        e2 = np.array([0.0, 0.0, 1.0]) if up_axis is None else up_axis
        e1 = np.cross(e2, normal)
        e1 /= max(np.linalg.norm(e1), 1e-12)
    key = float(np.linalg.norm(centroid - camera_centre)) + key_bias
    return _Prim(v, tuple(colour), material, normal, (v[0], e1, e2), holes, key, seed)


def _sun_vector(spec: SceneSpec) -> np.ndarray:
    az = math.radians(spec.sky.sun_azimuth_deg)
    el = math.radians(spec.sky.sun_elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


@dataclass(frozen=True, slots=True, eq=False)
class _World:
    fields: tuple[_TrackField, ...]
    prims: tuple[_Prim, ...]
    wires: tuple[_Wire, ...]
    shadows: tuple[tuple[np.ndarray, float], ...]  # ground polygons (K, 2) and strength
    leafy: tuple[tuple[np.ndarray, float], ...]  # foliage shadows: the same, dappled by light gaps
    tunnels: tuple[tuple[np.ndarray, np.ndarray, Tunnel], ...]  # portal point, tangent, spec
    sun: np.ndarray
    rain: np.ndarray


def _wall_shadow(base: np.ndarray, height: float, sun: np.ndarray) -> np.ndarray | None:
    """Ground polygon shaded by a vertical wall standing on `base` (2, 2) with `height`."""
    if sun[2] < math.sin(math.radians(4.0)):
        return None
    horizontal = sun[:2] / max(np.linalg.norm(sun[:2]), 1e-9)
    shift = -horizontal * min(height * math.hypot(sun[0], sun[1]) / sun[2], 80.0)
    return np.array([base[0], base[1], base[1] + shift, base[0] + shift])


def _cast_on_ground(points: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """Where sunlight throws points (N, 3) onto the ground Z = 0: (N, 2)."""
    return points[:, :2] - points[:, 2:3] * (sun[None, :2] / sun[2])


def _strip(line_xy: np.ndarray, width_m: float) -> np.ndarray:
    """Ground polygon (2N, 2) of a band `width_m` wide along a polyline (N, 2)."""
    step = np.gradient(line_xy, axis=0)
    normal = np.stack([step[:, 1], -step[:, 0]], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    half = 0.5 * width_m * normal
    return np.concatenate([line_xy - half, (line_xy + half)[::-1]])


def _casts_shadows(spec: SceneSpec, sun: np.ndarray) -> bool:
    """Is the sun strong and high enough (> 4° above the horizon) to cast visible shadows?"""
    return spec.lighting.sun > 0.02 and sun[2] > math.sin(math.radians(4.0))


def _build_world(spec: SceneSpec) -> _World:
    camera = spec.camera
    centre = camera.centre_world
    tracks = build_tracks(spec)
    fields = tuple(_TrackField(t, ts) for t, ts in zip(tracks, spec.tracks, strict=True))
    placer = _Placer(main_track_frame(spec))
    sun = _sun_vector(spec)
    has_sun = _casts_shadows(spec, sun)
    prims: list[_Prim] = []
    wires: list[_Wire] = []
    shadows: list[tuple[np.ndarray, float]] = []
    leafy: list[tuple[np.ndarray, float]] = []
    tunnels: list[tuple[np.ndarray, np.ndarray, Tunnel]] = []
    rng = np.random.default_rng(spec.texture_seed)

    def wall_shadow(
        points: np.ndarray, height: float, strength: float = 0.85, foliage: bool = False
    ) -> None:
        if has_sun:
            poly = _wall_shadow(points[:, :2], height, sun)
            if poly is not None:
                (leafy if foliage else shadows).append((poly, strength))

    mast_s: list[float] = []
    for obj in spec.objects:
        if isinstance(obj, Mast | Pole):
            t, n = placer.frame_at(obj.s_m)
            base = placer.points(obj.s_m, obj.lateral_m, 0.0)[0]
            half = obj.width_m / 2.0
            face = np.array(
                [
                    base - half * n + [0, 0, -0.4],
                    base + half * n + [0, 0, -0.4],
                    base + half * n + [0, 0, obj.height_m],
                    base - half * n + [0, 0, obj.height_m],
                ]
            )
            material = "metal" if isinstance(obj, Mast) else "wood"
            prims.append(_plane_prim(face, obj.colour, material, centre))
            side_lat = -np.sign(obj.lateral_m) * half
            side = np.array(
                [
                    base + side_lat * n + [0, 0, -0.4],
                    base + side_lat * n + 0.7 * obj.width_m * t + [0, 0, -0.4],
                    base + side_lat * n + 0.7 * obj.width_m * t + [0, 0, obj.height_m],
                    base + side_lat * n + [0, 0, obj.height_m],
                ]
            )
            dark = tuple(0.7 * c for c in obj.colour)
            prims.append(_plane_prim(side, dark, material, centre, key_bias=0.01))
            wall_shadow(np.array([base - half * n, base + half * n]), obj.height_m, 0.7)
            if isinstance(obj, Mast):
                mast_s.append(obj.s_m)
                target = obj.arm_to_m - np.sign(obj.lateral_m) * 0.8
                zc = spec.catenary.messenger_height_m if spec.catenary.over_tracks else 6.5
                for z_mast, z_end, thick in (
                    (zc + 0.3, zc + 0.3, 0.09),
                    (zc - 1.0, zc - 0.6, 0.06),
                ):
                    p0 = placer.points(obj.s_m, obj.lateral_m, z_mast)[0]
                    p1 = placer.points(obj.s_m, target, z_end)[0]
                    arm = np.array([p0, p1, p1 + [0, 0, thick], p0 + [0, 0, thick]])
                    prims.append(_plane_prim(arm, obj.colour, "metal", centre, key_bias=-0.02))
                    if has_sun:  # the cantilever's shadow reaches over the track
                        shadows.append((_cast_on_ground(arm, sun), 0.6))
            else:
                top = base + [0, 0, obj.height_m - 0.6]
                arm = np.array(
                    [
                        top - 0.8 * n,
                        top + 0.8 * n,
                        top + 0.8 * n + [0, 0, 0.12],
                        top - 0.8 * n + [0, 0, 0.12],
                    ]
                )
                prims.append(_plane_prim(arm, obj.colour, "wood", centre, key_bias=-0.02))
        elif isinstance(obj, Platform):
            side = 1.0 if obj.edge_lateral_m > 0 else -1.0
            e = obj.edge_lateral_m
            far = e + side * obj.width_m
            s_edges = _chunk_edges(obj.s_start_m, obj.s_end_m, camera)
            for sa, sb in zip(s_edges[:-1], s_edges[1:], strict=True):
                h = obj.height_m
                face = placer.points([sa, sb, sb, sa], e, [-0.3, -0.3, h, h])
                top = placer.points([sa, sb, sb, sa], [e, e, far, far], h)
                coping = placer.points([sa, sb, sb, sa], [e, e, e + side * 0.3, e + side * 0.3], h)
                lo, hi = e + side * obj.line_offset_m, e + side * (obj.line_offset_m + 0.15)
                line = placer.points([sa, sb, sb, sa], [lo, lo, hi, hi], h)
                group = _plane_prim(top, obj.colour, "paving", centre, seed=1)
                k = group.key
                prims.append(group)
                for poly, colour, material, bias in (
                    (coping, (0.78, 0.77, 0.74), "flat", -0.001),
                    (line, obj.line_colour, "flat", -0.002),
                    (face, obj.face_colour, "concrete", -0.003),
                ):
                    p = _plane_prim(poly, colour, material, centre)
                    prims.append(_replace_key(p, k + bias))
                wall_shadow(placer.points([sa, sb], e, 0.0), h, 0.6)
            if obj.s_start_m > 9.0:
                end = placer.points(
                    obj.s_start_m, [e, far, far, e], [-0.3, -0.3, obj.height_m, obj.height_m]
                )
                prims.append(_plane_prim(end, obj.face_colour, "concrete", centre, key_bias=-0.01))
        elif isinstance(obj, Bridge):
            deck = 10.0
            s0, s1 = obj.s_m, obj.s_m + deck
            span, pier, clr = obj.half_span_m, obj.pier_lateral_m, obj.clearance_m
            top = clr + obj.thickness_m + 1.0
            outline_lat = [-span, -pier, -pier, pier, pier, span, span, -span]
            outline_z = [-0.5, -0.5, clr, clr, -0.5, -0.5, top, top]
            face = placer.points(s0, outline_lat, outline_z)
            under = placer.points([s0, s1, s1, s0], [-pier, -pier, pier, pier], clr)
            dark = tuple(0.55 * c for c in obj.colour)
            prims.append(_plane_prim(under, dark, "concrete", centre))
            for lat in (-pier, pier):
                wall = placer.points([s0, s1, s1, s0], lat, [-0.5, -0.5, clr, clr])
                prims.append(_plane_prim(wall, obj.colour, "concrete", centre, key_bias=1.0))
            prims.append(_plane_prim(face, obj.colour, "concrete", centre, key_bias=-1.0))
            shift = np.zeros(2)
            if has_sun:
                horizontal = sun[:2] / max(np.linalg.norm(sun[:2]), 1e-9)
                shift = -horizontal * min(clr * math.hypot(sun[0], sun[1]) / sun[2], 40.0)
            foot = placer.points([s0, s1, s1, s0], [-span, -span, span, span], 0.0)[:, :2]
            shadows.append((foot + shift, 0.9 if has_sun else 0.5))
            shadows.append((foot, 0.5))
        elif isinstance(obj, Tunnel):
            t, n = placer.frame_at(obj.s_m)
            c = obj.centre_lateral_m
            hw, h = obj.half_width_m, obj.height_m
            spring = h - 0.6 * hw
            angles = np.linspace(math.pi, 0.0, 17)
            arch_lat = np.concatenate([[c - hw], c + hw * np.cos(angles), [c + hw]])
            arch_z = np.concatenate([[-0.5], spring + 0.6 * hw * np.sin(angles), [-0.5]])
            ring_lat = np.concatenate(
                [[c - hw - 1.2], c + (hw + 1.2) * np.cos(angles), [c + hw + 1.2]]
            )
            ring_z = np.concatenate([[-0.5], spring + (0.6 * hw + 1.2) * np.sin(angles), [-0.5]])
            hole = placer.points(obj.s_m, arch_lat, arch_z)
            ring = placer.points(obj.s_m, ring_lat, ring_z)
            lat = np.linspace(-1500.0, 1500.0, 61) + c
            prof = noise_1d(int(rng.integers(0, 1000)))[:61]
            hill_top = h + 6.0 + 30.0 * np.exp(-(((lat - c) / 250.0) ** 2)) + 8.0 * prof
            hill = placer.points(
                obj.s_m,
                np.concatenate([lat, lat[::-1]]),
                np.concatenate([hill_top, np.full(61, -0.5)]),
            )
            prims.append(
                _plane_prim(hill, obj.hill_colour, "foliage", centre, holes=(ring,), seed=7)
            )
            prims.append(
                _plane_prim(ring, obj.colour, "concrete", centre, holes=(hole,), key_bias=-0.01)
            )
            portal = placer.points(obj.s_m, c, 0.0)[0]
            tunnels.append((portal, t, obj))
        elif isinstance(obj, TreeLine):
            prof = noise_1d(obj.seed % 997 + 11)
            prof2 = noise_1d(obj.seed % 991 + 23)
            s_edges = _chunk_edges(obj.s_start_m, obj.s_end_m, camera, fine=3.0)
            tone = np.random.default_rng(obj.seed)
            crown = float(tone.uniform(4.0, 9.0))  # tree crown spacing along the line, metres
            for sa, sb in zip(s_edges[:-1], s_edges[1:], strict=True):
                top_s = np.linspace(sb, sa, max(7, int((sb - sa) / crown * 3) + 2))
                idx = (top_s * 3.0).astype(int) % len(prof)
                idx2 = (top_s * 0.5).astype(int) % len(prof2)
                bumps = np.abs(np.sin(math.pi * top_s / crown + 3.0 * prof[idx])) ** 0.6
                # Ends taper so a tree line starts and stops with smaller trees, not a wall.
                taper = np.clip(
                    np.minimum(top_s - obj.s_start_m, obj.s_end_m - top_s) / 25.0, 0.15, 1.0
                )
                heights = obj.height_m * taper * (0.55 + 0.3 * prof2[idx2] + 0.3 * bumps)
                lat = obj.lateral_m + 2.0 * prof2[(idx2 + 100) % len(prof2)]
                poly = np.concatenate(
                    [
                        placer.points([sa, sb], [lat[-1], lat[0]], -0.5),
                        placer.points(top_s, lat, heights),
                    ]
                )
                hue = tone.normal(0.0, 1.0)
                shift = np.array([0.025, 0.02, -0.01]) * hue  # yellower or bluer greens
                colour = tuple(
                    float(np.clip(c * (1 + 0.12 * tone.normal()) + d, 0, 1))
                    for c, d in zip(obj.colour, shift, strict=True)
                )
                prims.append(_plane_prim(poly, colour, "foliage", centre, seed=obj.seed))
                wall_shadow(
                    placer.points([sa, sb], [lat[-1], lat[0]], 0.0),
                    float(heights.mean()),
                    0.85,
                    foliage=True,
                )
        elif isinstance(obj, Bush):
            t, n = placer.frame_at(obj.s_m)
            base = placer.points(obj.s_m, obj.lateral_m, 0.0)[0]
            local = np.random.default_rng(obj.seed)
            ang = np.linspace(0, 2 * math.pi, 20, endpoint=False)
            radius = 1.0 + 0.22 * local.standard_normal(20)
            lat = 0.5 * obj.width_m * radius * np.cos(ang)
            z = np.maximum(0.5 * obj.height_m * (1.0 + radius * np.sin(ang)), -0.3)
            poly = base + lat[:, None] * n + z[:, None] * np.array([0, 0, 1.0])
            prims.append(_plane_prim(poly, obj.colour, "foliage", centre, seed=obj.seed))
            wall_shadow(
                np.array([base - 0.5 * obj.width_m * n, base + 0.5 * obj.width_m * n]),
                obj.height_m,
                0.45,
                foliage=True,
            )
        elif isinstance(obj, Fence):
            if obj.style == "wall":
                s_edges = _chunk_edges(obj.s_start_m, obj.s_end_m, camera)
                for sa, sb in zip(s_edges[:-1], s_edges[1:], strict=True):
                    wall = placer.points(
                        [sa, sb, sb, sa], obj.lateral_m, [-0.3, -0.3, obj.height_m, obj.height_m]
                    )
                    prims.append(_plane_prim(wall, obj.colour, "panel", centre))
                    wall_shadow(placer.points([sa, sb], obj.lateral_m, 0.0), obj.height_m)
            else:
                for s in np.arange(obj.s_start_m, obj.s_end_m, 2.5):
                    t, n = placer.frame_at(s)
                    base = placer.points(s, obj.lateral_m, 0.0)[0]
                    post = np.array(
                        [
                            base - 0.04 * n + [0, 0, -0.2],
                            base + 0.04 * n + [0, 0, -0.2],
                            base + 0.04 * n + [0, 0, obj.height_m],
                            base - 0.04 * n + [0, 0, obj.height_m],
                        ]
                    )
                    prims.append(_plane_prim(post, obj.colour, "flat", centre))
                s = np.arange(max(obj.s_start_m, 8.5), obj.s_end_m, 2.5)
                for frac in (0.35, 0.7, 1.0):
                    wires.append(
                        _Wire(placer.points(s, obj.lateral_m, frac * obj.height_m), obj.colour, 0.5)
                    )
        elif isinstance(obj, Building):
            side = 1.0 if obj.lateral_m > 0 else -1.0
            s0, s1 = obj.s_m, obj.s_m + obj.length_m
            near_lat, far_lat = obj.lateral_m, obj.lateral_m + side * obj.depth_m
            front = placer.points(
                [s0, s1, s1, s0], near_lat, [-0.3, -0.3, obj.height_m, obj.height_m]
            )
            end = placer.points(
                s0, [near_lat, far_lat, far_lat, near_lat], [-0.3, -0.3, obj.height_m, obj.height_m]
            )
            prims.append(_plane_prim(front, obj.colour, "building", centre))
            prims.append(
                _plane_prim(
                    end, tuple(0.8 * c for c in obj.colour), "building", centre, key_bias=-0.5
                )
            )
            wall_shadow(placer.points([s0, s1], near_lat, 0.0), obj.height_m)
            wall_shadow(placer.points(s0, [near_lat, far_lat], 0.0), obj.height_m)

    if spec.catenary.over_tracks and mast_s:
        unique_s = np.unique(np.round(mast_s, 3))
        spacing = float(np.median(np.diff(unique_s))) if len(unique_s) > 1 else 55.0
        s = np.arange(min(mast_s), max(mast_s), 2.0)
        phase = ((s - min(mast_s)) % spacing) / spacing
        sag = 0.9 * 4.0 * phase * (1.0 - phase)
        zigzag = 0.2 * np.where(np.floor((s - min(mast_s)) / spacing) % 2 == 0, 1, -1)
        zigzag = zigzag * (1 - 2 * np.abs(phase - 0.5)) + 0.0
        for index in spec.catenary.over_tracks:
            track_spec = spec.tracks[index] if index < len(spec.tracks) else None
            if track_spec is None or track_spec.role == "diverging":
                continue
            lat = track_spec.offset_m if track_spec.role == "parallel" else 0.0
            lat = lat + (spec.tracks[0].start_x_m if index == 0 else 0.0)
            wires.append(
                _Wire(
                    placer.points(s, lat + zigzag, spec.catenary.contact_height_m),
                    spec.catenary.colour,
                    0.85,
                )
            )
            wires.append(
                _Wire(
                    placer.points(s, lat, spec.catenary.messenger_height_m - sag),
                    spec.catenary.colour,
                    0.75,
                )
            )
            if has_sun:
                # A 1-2 cm wire under a 0.5 deg sun: a soft line ~1 cm + 0.9 % of its height wide,
                # faint because the penumbra is wider than the umbra.
                for wire in wires[-2:]:
                    z = float(wire.points[:, 2].mean())
                    width = 0.012 + 0.0093 * z
                    line = _cast_on_ground(wire.points, sun)
                    shadows.append((_strip(line, width), min(0.45, 0.45 * 0.04 / width)))

    rain = np.zeros((0, 5))
    if spec.weather.rain > 0:
        rain = fx.make_rain_streaks(
            spec.weather.rain_seed,
            (spec.width, spec.height),
            spec.weather.rain,
            spec.weather.rain_angle_deg,
        )
    prims.sort(key=lambda p: -p.key)
    return _World(
        fields, tuple(prims), tuple(wires), tuple(shadows), tuple(leafy), tuple(tunnels), sun, rain
    )


def _replace_key(prim: _Prim, key: float) -> _Prim:
    return _Prim(
        prim.vertices,
        prim.colour,
        prim.material,
        prim.normal,
        prim.axes,
        prim.holes,
        key,
        prim.seed,
    )


def _chunk_edges(s0: float, s1: float, camera: Camera, fine: float = 2.0) -> np.ndarray:
    """Arc-length cuts for long objects: fine near the camera, coarser far away."""
    edges = [s0]
    while edges[-1] < s1:
        step = float(np.clip(0.04 * max(edges[-1], 1.0), fine, 60.0))
        edges.append(min(edges[-1] + step, s1))
    return np.array(edges)


@functools.lru_cache(maxsize=4)
def _world(spec: SceneSpec) -> _World:
    return _build_world(spec)


# ---- projection helpers ----------------------------------------------------------------------
def _clip_near(points_cam: np.ndarray, near: float = 0.3) -> np.ndarray:
    """Sutherland-Hodgman clip of a polygon (K, 3) in camera coordinates to z >= near."""
    out = []
    k = len(points_cam)
    for i in range(k):
        a, b = points_cam[i], points_cam[(i + 1) % k]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _project_polygon(camera: Camera, vertices: np.ndarray, grid: _Grid) -> np.ndarray | None:
    """World polygon -> padded-grid px (K', 2), clipped at the near plane; None if invisible."""
    rotation, centre = _camera_frame(camera)
    cam = (vertices - centre) @ rotation.T
    cam = _clip_near(cam)
    if len(cam) < 3:
        return None
    x, y = camera.distort(cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2])
    cx, cy = camera.principal_point
    uv = np.stack([camera.fx * x + cx, camera.fy * y + cy], axis=1)
    return grid.to_grid(uv)


@functools.lru_cache(maxsize=8)
def _camera_frame(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(rotation (3, 3), centre (3,)) of a camera, computed once (read-only; called per polygon)."""
    rotation, centre = camera.rotation, camera.centre_world
    rotation.flags.writeable = False
    centre.flags.writeable = False
    return rotation, centre


def _outside_grid(camera: Camera, vertices: np.ndarray, grid: _Grid) -> bool:
    """Say whether a polygon (K, 3) surely misses the grid.

    True when all its vertices lie behind the camera, or all in front and projected beyond one
    side of the grid (with a 15 % margin for the edges, which radial distortion bends). A cheap
    test on the vertices only, so that a 224 crop does not densify and project every
    mast, tree and shadow of the scene.
    """
    rotation, centre = _camera_frame(camera)
    cam = (vertices - centre) @ rotation.T
    z = cam[:, 2]
    if (z < 0.3).all():
        return True
    if (z < 0.3).any():
        return False
    x, y = camera.distort(cam[:, 0] / z, cam[:, 1] / z)
    cx, cy = camera.principal_point
    uv = grid.to_grid(np.stack([camera.fx * x + cx, camera.fy * y + cy], axis=1))
    pad_x, pad_y = 0.15 * camera.width * grid.sx, 0.15 * camera.height * grid.sy
    return bool(
        uv[:, 0].max() < -pad_x
        or uv[:, 0].min() > grid.width + pad_x
        or uv[:, 1].max() < -pad_y
        or uv[:, 1].min() > grid.height + pad_y
    )


def _densify(vertices: np.ndarray, max_edge_m: float) -> np.ndarray:
    """Insert points along long edges so radial distortion bends them (and near clipping works)."""
    a = np.asarray(vertices, np.float64)
    step = np.roll(a, -1, axis=0) - a
    pieces = np.maximum(1, (np.linalg.norm(step, axis=1) / max_edge_m).astype(np.int64))
    edge = np.repeat(np.arange(len(a)), pieces)
    # Index of each inserted point within its edge: 0 .. pieces - 1.
    within = np.arange(len(edge)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    t = within / pieces[edge]
    return a[edge] + t[:, None] * step[edge]


# ---- shading ----------------------------------------------------------------------------------
class _Textures:
    """Per-scene texture choices: rotation, offsets and noise tiles."""

    def __init__(self, spec: SceneSpec) -> None:
        rng = np.random.default_rng(spec.texture_seed + 17)
        angle = math.radians(spec.ground.texture_angle_deg)
        self.cos, self.sin = math.cos(angle), math.sin(angle)
        self.offsets = rng.uniform(0, 4096, size=(8, 2))
        self.noise_ids = rng.integers(0, 8, size=4)
        # Track-area appearance drawn here (after the draws above, so older choices keep their
        # values): cellular stones vs the scikit-image gravel photograph, per-stone colour
        # spread, rusty-brown soiling between the rails, oil-darkened centre, weeds in the cribs.
        self.extra_offsets = rng.uniform(0, 4096, size=(8, 2))
        self.stone_weight = float(rng.choice([1.0, 0.75, 0.5], p=[0.45, 0.4, 0.15]))
        self.stone_hue_spread = float(rng.uniform(0.04, 0.16))
        self.rust_between = float(rng.uniform(0.2, 0.7)) if rng.random() < 0.3 else 0.0
        self.oil = float(rng.uniform(0.2, 0.6)) if rng.random() < 0.25 else 0.0
        self.weeds = float(rng.uniform(0.1, 0.6)) if rng.random() < 0.35 else 0.0
        self.sleeper_wear = float(rng.uniform(0.0, 1.0))
        # Half-width of the polished running band as a fraction of the rail head (wheel contact
        # is narrower than the head; worn curves and lighting widen the band).
        self.band_half = float(rng.uniform(0.18, 0.34))

    def lookup(
        self,
        tex: MipTexture,
        x,
        y,
        tile_m: float,
        footprint_m,
        slot: int = 0,
        rot=True,
        smooth: bool = False,
    ):
        """Sample `tex` tiled every `tile_m` metres at world (x, y); smooth = nearest mip level."""
        if rot:
            x, y = x * self.cos - y * self.sin, x * self.sin + y * self.cos
        k = tex.side / tile_m
        ox, oy = self.offsets[slot] if slot < 8 else self.extra_offsets[slot - 8]
        return tex.sample(x * k + ox, y * k + oy, footprint_m * k, blend_levels=not smooth)


def _shade_ground(
    spec: SceneSpec,
    world: _World,
    g: dict[str, np.ndarray],
    tex: _Textures,
) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (N, 3) and rail-mask flags (N,) of ground points."""
    ground = spec.ground
    x, y, fp = g["x"], g["y"], g["footprint"]
    n = len(x)
    noise_a = texture(f"noise{tex.noise_ids[0]}")
    noise_b = texture(f"noise{tex.noise_ids[1]}")
    large = tex.lookup(noise_a, x, y, 60.0, fp, slot=1, smooth=True)
    huge = tex.lookup(noise_b, x, y, 400.0, fp, slot=2, smooth=True)

    # Surroundings.
    surface = ground.surface
    tex_name, tile = {
        "grass": ("grass", 0.8),
        "dry_grass": ("grass", 0.9),
        "soil": ("fine0", 3.0),
        "sand": ("fine1", 2.5),
        "snow": ("fine2", 6.0),
        "asphalt": ("asphalt", 3.0),
        "brick": ("brick", 1.8),
        "cobbles": ("cobbles", 2.6),
    }[surface]
    value = tex.lookup(texture(tex_name), x, y, tile, fp, slot=3)
    if surface in ("grass", "dry_grass", "soil"):
        detail = tex.lookup(texture("fine3"), x, y, 9.0, fp, slot=4)
        value = 0.75 * value + 0.25 * detail
    if surface == "snow":
        value = 0.6 + 0.4 * value
    colour = _ramp(ground.surface_dark, ground.surface_light, np.clip(value, 0, 1))
    patch = _smoothstep(0.45, 0.75, large)
    if surface in ("grass", "dry_grass"):
        other = _ramp((0.20, 0.17, 0.10), (0.55, 0.48, 0.33), value)
        colour = _lerp(colour, other, 0.6 * patch * (0.3 + 0.7 * huge))
    colour *= (0.8 + 0.4 * huge)[:, None]
    snow_patch = None
    if ground.snow_cover > 0 and surface != "snow":
        # Old snow lies in drifts: a smooth few-metre field decides where, cover how much.
        snow_patch = 0.65 * tex.lookup(texture("fine1"), x, y, 7.0, fp, slot=12, smooth=True)
        snow_patch += 0.35 * large
        lie = 1.0 - 0.8 * ground.snow_cover
        lying = _smoothstep(lie, lie + 0.1, snow_patch)
        colour = _lerp(colour, _snow_rgb(value), lying)

    rail_flag = np.zeros(n, bool)
    if not world.fields:
        return colour, rail_flag

    locals_: list[dict[str, np.ndarray]] = []
    for f in world.fields:
        if f.spec.role == "parallel":
            locals_.append(f.derived(locals_[f.spec.parent], f.spec.offset_m))
        else:
            locals_.append(f.local(x, y))
    # Ballast and track textures are only looked up near some track (a fraction of the ground).
    reach = ground.ballast_shoulder_m + 1.8
    is_near = np.zeros(n, bool)
    for loc in locals_:
        is_near |= loc["ok"] & (np.abs(loc["d"]) < reach)
    near = np.flatnonzero(is_near)
    gravel = np.zeros(n, np.float32)
    if len(near) == 0:
        return colour, rail_flag
    xn, yn, fpn = x[near], y[near], fp[near]
    # Crushed stone: a cellular stone tile (~1.5 stones in each of 32 x 32 cells, so ~39 stones
    # per tile side) optionally mixed with the scikit-image gravel photograph; the mip chain
    # averages the stones away with distance.
    stone_tile = ground.ballast_stone_m * 39.0
    # Grazing views squash the pixel footprint into a long ellipse; an isotropic mip level would
    # blur the stones away across the track too. Two taps along the long axis, each filtered
    # at a quarter of it, keep them visible across (as in real photographs) at little aliasing.
    ax_n, ay_n, bx_n, by_n = g["ax"][near], g["ay"][near], g["bx"][near], g["by"][near]
    a_long = np.hypot(ax_n, ay_n) >= np.hypot(bx_n, by_n)
    major_x = np.where(a_long, ax_n, bx_n)
    major_y = np.where(a_long, ay_n, by_n)
    major = np.hypot(major_x, major_y)
    minor = np.abs(ax_n * by_n - ay_n * bx_n) / np.maximum(major, 1e-9)
    # A small sharpening bias (like in-camera sharpening) keeps 2-3 px stones crisp.
    fp_tap = 0.7 * np.maximum(minor, 0.25 * major)
    stones = 0.5 * (
        tex.lookup(
            texture("stones"), xn + 0.25 * major_x, yn + 0.25 * major_y, stone_tile, fp_tap, slot=8
        )
        + tex.lookup(
            texture("stones"), xn - 0.25 * major_x, yn - 0.25 * major_y, stone_tile, fp_tap, slot=8
        )
    )
    if tex.stone_weight < 1.0:
        gravel_tile = ground.ballast_stone_m * 512 / 18.0
        photo = tex.lookup(texture("gravel"), xn, yn, gravel_tile, fpn, slot=5)
        stones = tex.stone_weight * stones + (1.0 - tex.stone_weight) * photo
    gravel[near] = stones
    dist_h = np.hypot(x, y)
    stone_tone = np.zeros(n, np.float32)
    stone_tone[near] = (
        tex.lookup(texture("stones_tone"), xn, yn, stone_tile, fp_tap, slot=8, smooth=True) - 0.5
    )
    if not ground.embedded:
        # Ballast bed: union over tracks, edge roughened by noise.
        m = len(near)
        ballast_w = np.zeros(m, np.float32)
        near_rails = np.zeros(m, np.float32)
        lrg = large[near]
        grv = gravel[near]
        edge_noise = 0.6 * (lrg - 0.5) + 0.5 * (
            tex.lookup(texture("fine1"), xn, yn, 5.0, fpn, slot=6, smooth=True) - 0.5
        )
        sh = ground.ballast_shoulder_m + edge_noise
        for loc in locals_:
            ad = np.where(loc["ok"][near], np.abs(loc["d"][near]), 1e3)
            ballast_w = np.maximum(ballast_w, 1.0 - _smoothstep(sh - 0.1, sh + 0.9, ad))
            near_rails = np.maximum(near_rails, 1.0 - _smoothstep(0.3, 1.3, ad))
        b_colour = _ramp(
            _neutral_stone(ground.ballast_dark), _neutral_stone(ground.ballast_light), grv
        )
        # Stone-by-stone variation: brighter/darker and warmer/cooler along the grey-brown axis
        # (real ballast mixes grey, brown-grey and rust-stained stones, never pink or green).
        tone = stone_tone[near]
        b_colour *= (1.0 + 0.5 * tex.stone_hue_spread * tone)[:, None]
        b_colour *= 1.0 + tex.stone_hue_spread * tone[:, None] * _WARM_AXIS[None, :]
        b_colour *= (0.88 + 0.24 * lrg)[:, None]
        if tex.weeds > 0 or ground.overgrowth > 0:
            # Grass tufts, weeds and dead leaves in the cribs and on the shoulders; overgrowth
            # (little-used lines) is densest between the rails, where no one sprays or walks.
            amount = tex.weeds + 1.5 * ground.overgrowth * (0.5 + 0.5 * near_rails)
            # Smooth noise places the tufts (~0.3 m); rough noise frays their edges into blades.
            clump = tex.lookup(
                texture(f"noise{tex.noise_ids[2]}"), xn, yn, 2.5, fpn, slot=10, smooth=True
            )
            blades = tex.lookup(texture("fine3"), xn, yn, 0.8, fpn, slot=11, smooth=True)
            tuft = clump + 0.35 * (blades - 0.5) + 0.2 * (lrg - 0.5)
            weed = _smoothstep(0.78 - 0.25 * amount, 0.9 - 0.25 * amount, tuft)
            green = _ramp((0.08, 0.11, 0.04), (0.36, 0.42, 0.17), grv)
            dead = _ramp((0.14, 0.10, 0.05), (0.48, 0.38, 0.22), grv)
            # Weeds that grow through the ballast are alive; tufts in the cribs often dry.
            withered = _smoothstep(0.4, 0.7, huge[near]) * (1.0 - 0.7 * ground.overgrowth)
            plant = _lerp(green, dead, withered)
            b_colour = _lerp(b_colour, plant, np.clip(weed, 0.0, 0.95))
        # Dust: fine light-brown powder settles in patches, mostly on the shoulders.
        dust_patch = _smoothstep(0.5, 0.8, huge[near] * 0.5 + lrg * 0.5)
        b_colour = _lerp(
            b_colour, _ramp((0.30, 0.27, 0.23), (0.62, 0.57, 0.50), grv), 0.35 * dust_patch
        )
        dirt = ground.dirt_between * near_rails * (0.4 + 0.6 * lrg)
        dirty = _ramp((0.08, 0.07, 0.06), (0.38, 0.32, 0.26), grv)
        if tex.rust_between > 0:  # brake dust and rail wear stain the crib ballast rust-brown
            rusty = _ramp((0.14, 0.08, 0.05), (0.46, 0.30, 0.19), grv)
            dirty = _lerp(dirty, rusty, np.full(m, tex.rust_between, np.float32))
        b_colour = _lerp(b_colour, dirty, np.clip(dirt, 0, 1))
        if tex.oil > 0:  # oil and grease drip along the track centre
            centre = np.zeros(m, np.float32)
            for loc in locals_:
                ad = np.where(loc["ok"][near], np.abs(loc["d"][near]), 1e3)
                centre = np.maximum(centre, 1.0 - _smoothstep(0.15, 0.6, ad))
            oil = tex.oil * centre * _smoothstep(0.3, 0.7, lrg)
            b_colour *= (1.0 - 0.6 * oil)[:, None]
        if ground.wetness > 0:
            b_colour = _wet_stones(b_colour, grv, dist_h[near], ground.wetness, spec.sky.horizon)
        if ground.snow_cover > 0:
            if snow_patch is None:  # snowfield scenes: snow on the stone tops everywhere
                snow = _smoothstep(
                    1.0 - ground.snow_cover, 1.15 - ground.snow_cover, 0.5 * grv + 0.5 * lrg
                )
            else:  # patchy old snow, lying longest between the rails; stone tops poke through
                field = 0.3 * grv + 0.7 * snow_patch[near] + 0.2 * near_rails
                snow = _smoothstep(1.0 - ground.snow_cover, 1.12 - ground.snow_cover, field)
            b_colour = _lerp(b_colour, _snow_rgb(grv), snow)
        colour[near] = _lerp(colour[near], b_colour, ballast_w)
    else:
        colour[near] = _embedded_bed(spec, locals_, near, g, tex, colour[near], large[near])
    if ground.markings.any:
        colour = _paint_markings(ground.markings, locals_[0], g, colour, large)
    leaf_a = leaf_rgb = None
    if ground.leaves > 0:
        leaf_a, leaf_rgb = _leaf_litter(ground.leaves, g, tex, large)
        colour = _lerp(colour, leaf_rgb, leaf_a)

    for field_, loc in zip(world.fields, locals_, strict=True):
        track_spec = field_.spec
        half_outer = field_.half_outer
        gauge = field_.track.gauge_m
        head = field_.track.rail_head_m
        sel = np.flatnonzero(
            loc["ok"] & (np.abs(loc["d"]) < field_.track.sleeper_length_m / 2 + 0.4)
        )
        if len(sel) == 0:
            continue
        s = loc["s"][sel]
        d = loc["d"][sel]
        tx, ty = loc["tx"][sel], loc["ty"][sel]
        ax, ay, bx, by = g["ax"][sel], g["ay"][sel], g["bx"][sel], g["by"][sel]
        # Extent of the pixel footprint in d and s (box filter widths for the analytic bands).
        f_d = np.maximum(np.abs(ax * ty - ay * tx) + np.abs(bx * ty - by * tx), 1e-4)
        f_s = np.maximum(np.abs(ax * tx + ay * ty) + np.abs(bx * tx + by * ty), 1e-4)
        col = colour[sel]
        grav = gravel[sel]
        dh = dist_h[sel]
        lrg = large[sel]

        if track_spec.sleeper != "none":
            period = track_spec.sleeper_spacing_m
            width = track_spec.sleeper_width_m
            half_len = field_.track.sleeper_length_m / 2.0
            phase = s - track_spec.sleeper_phase_m
            # The near vertical face of each sleeper shows above the crib ballast: on the ground
            # plane it spans face_height * distance / camera height (grazing view).
            crib = 1.0 - track_spec.ballast_cover
            face = np.minimum(
                SLEEPER_FACE_M * crib * dh / spec.camera.height_m, 0.6 * (period - width)
            )
            top_cov = _periodic_coverage(phase, f_s, period, 0.0, width)
            face_cov = _face_cov(phase, f_s, period, face)
            len_cov = _interval_coverage(d, f_d, -half_len, half_len)
            burial = _smoothstep(
                1.05 - 0.6 * track_spec.ballast_cover,
                1.25 - 0.6 * track_spec.ballast_cover,
                grav + 0.4 * (np.abs(d) / half_len) ** 4,
            )
            top_cov = top_cov * len_cov * (1.0 - burial)
            face_cov = face_cov * len_cov * (1.0 - 0.5 * burial)
            # Each sleeper has its own age and tone (a hash of its index along the track).
            index = np.floor(phase / period)
            own = np.modf(np.abs(np.sin(index * 12.9898 + 0.5) * 43758.547))[0].astype(np.float32)
            ends = _smoothstep(0.72, 1.0, np.abs(d) / half_len)
            stain = tex.lookup(texture("fine1"), d, s, 0.9, f_d, slot=9, rot=False, smooth=True)
            stain = _smoothstep(0.5, 0.8, stain) * tex.sleeper_wear
            # Rail seats: rust and grease run down from the rail foot onto the sleeper.
            seat = 1.0 - _smoothstep(0.06, 0.2, np.abs(np.abs(d) - (gauge + head) / 2.0))
            if track_spec.sleeper == "concrete":
                grain = tex.lookup(texture("fine2"), d, s, 1.5, f_d, slot=7, rot=False)
                base = np.array([0.63, 0.62, 0.59], np.float32) * (0.8 + 0.28 * grain)[:, None]
                base *= (0.9 + 0.15 * lrg)[:, None] * (0.92 + 0.14 * own)[:, None]
                base *= (1.0 - 0.2 * ends - 0.25 * stain)[:, None]
                base = _lerp(base, np.broadcast_to(_SEAT_RUST, base.shape), 0.35 * seat)
            else:
                grain = tex.lookup(texture("wood"), d, s, 2.6, f_d, slot=7, rot=False)
                base = _ramp((0.07, 0.055, 0.04), (0.36, 0.28, 0.2), grain)
                base *= (0.7 + 0.5 * own)[:, None] * (1.0 - 0.3 * stain - 0.1 * ends)[:, None]
            if ground.snow_cover > 0:
                if snow_patch is None:
                    on_top = np.full(len(sel), 0.7 * ground.snow_cover, np.float32)
                else:  # flat sleeper tops hold the patchy snow as sheets
                    lie = 1.05 - ground.snow_cover
                    on_top = 0.95 * _smoothstep(lie, lie + 0.1, snow_patch[sel] + 0.1)
                base = _lerp(base, np.full((len(sel), 3), 0.9, np.float32), on_top)
            col = _lerp(col, base * 0.72, face_cov)
            col = _lerp(col, base, top_cov)
            if leaf_a is not None:  # leaves lie on the sleepers too (the ballast's were covered)
                on_sleeper = np.clip(top_cov + face_cov, 0.0, 1.0)
                col = _lerp(col, leaf_rgb[sel], leaf_a[sel] * on_sleeper)
            # Fastenings (clips and plates) on each sleeper next to the rail feet.
            clip_s = _periodic_coverage(phase, f_s, period, 0.25 * width, 0.75 * width)
            inner = gauge / 2.0
            clip_d = _interval_coverage(
                np.abs(d), f_d, inner - 0.12, inner - 0.01
            ) + _interval_coverage(np.abs(d), f_d, inner + head + 0.01, inner + head + 0.12)
            clip_colour = np.array(
                [0.09, 0.09, 0.10] if track_spec.sleeper == "concrete" else [0.16, 0.11, 0.08],
                np.float32,
            )
            clip_w = 0.9 * clip_s * clip_d * (1 - burial)
            col = _lerp(col, np.broadcast_to(clip_colour, col.shape), clip_w)
            # The clip's curved steel top catches the light: a small metallic highlight.
            glint_s = _periodic_coverage(phase, f_s, period, 0.4 * width, 0.6 * width)
            glint_d = _interval_coverage(
                np.abs(d), f_d, inner - 0.08, inner - 0.05
            ) + _interval_coverage(np.abs(d), f_d, inner + head + 0.05, inner + head + 0.08)
            col = _lerp(
                col, np.broadcast_to(_CLIP_METAL, col.shape), 0.6 * glint_s * glint_d * (1 - burial)
            )

        # Rails: head, running band and the side facing the camera (web and foot).
        shine = track_spec.rail_shine
        streak = tex.lookup(
            texture("fine0"), s * 0.05, d * 0.0 + 3.0, 1.0, f_s * 0.05, slot=0, rot=False
        )
        rust = np.array([0.34, 0.21, 0.12], np.float32)
        steel = np.array([0.46, 0.46, 0.47], np.float32)
        head_colour = rust + (steel - rust) * shine
        grazing = _smoothstep(4.0, 60.0, dh)
        band_gain = shine * (0.55 + 0.45 * grazing) * (0.8 + 0.4 * streak)
        bright = np.array([0.93, 0.94, 0.96], np.float32)
        dcam = loc["dcam"][sel]
        for sign in (-1.0, 1.0):
            centre = sign * (gauge / 2.0 + head / 2.0)
            lo, hi = centre - head / 2.0, centre + head / 2.0
            if ground.embedded:
                groove_lo = lo - 0.04 if sign > 0 else hi
                groove_hi = lo if sign > 0 else hi + 0.04
                col = _lerp(
                    col,
                    np.broadcast_to(np.float32(0.06), col.shape),
                    0.9 * _interval_coverage(d, f_d, groove_lo, groove_hi),
                )
            else:
                side_w = (
                    RAIL_HEIGHT_M * np.abs(centre - dcam) / (spec.camera.height_m + RAIL_HEIGHT_M)
                )
                towards = dcam < centre  # the camera sees the rail side facing it
                side_lo = np.where(towards, lo - side_w, hi)
                side_hi = np.where(towards, lo, hi + side_w)
                foot_lo = np.where(towards, side_lo - 0.035, side_hi)
                foot_hi = np.where(towards, side_lo, side_hi + 0.035)
                shadow_lo = np.where(towards, hi, lo - 0.03)
                shadow_hi = np.where(towards, hi + 0.03, lo)
                col = col * (1.0 - 0.45 * _interval_coverage(d, f_d, shadow_lo, shadow_hi))[:, None]
                foot_colour = rust * 0.75
                col = _lerp(
                    col,
                    np.broadcast_to(foot_colour, col.shape),
                    _interval_coverage(d, f_d, foot_lo, foot_hi),
                )
                side_colour = rust * (0.55 + 0.2 * shine)
                col = _lerp(
                    col,
                    np.broadcast_to(side_colour, col.shape),
                    _interval_coverage(d, f_d, side_lo, side_hi),
                )
            col = _lerp(
                col, np.broadcast_to(head_colour, col.shape), _interval_coverage(d, f_d, lo, hi)
            )
            band = _interval_coverage(
                d, f_d, centre - tex.band_half * head, centre + (tex.band_half - 0.04) * head
            )
            col = _lerp(col, np.broadcast_to(bright, col.shape), np.clip(band * band_gain, 0, 1))
        colour[sel] = col
        rail_flag[sel] |= np.abs(d) <= half_outer
    return colour, rail_flag


_SEAT_RUST = np.array([0.36, 0.25, 0.17], np.float32)
_CLIP_METAL = np.array([0.42, 0.42, 0.43], np.float32)

# Unit chroma direction from bluish grey to warm brown (relative channel gains).
_WARM_AXIS = np.array([0.55, 0.1, -0.65], np.float32)


def _neutral_stone(colour) -> np.ndarray:
    """Project a ballast palette colour onto the grey-to-brown line (removes pink/green casts).

    Keeps luminance and the warm/cool component; drops the magenta/green component that random
    per-channel jitter produces.
    """
    rgb = np.asarray(colour, np.float32)
    grey = float(rgb.mean())
    chroma = rgb - grey
    axis = _WARM_AXIS - _WARM_AXIS.mean()
    axis = axis / np.linalg.norm(axis)
    warm = float(np.clip(chroma @ axis, -0.04, 0.12))
    return np.clip(grey + warm * axis, 0.0, 1.0).astype(np.float32)


_SNOW = np.array([0.86, 0.88, 0.92], np.float32)
# Autumn leaf colours, from fresh to rotten (a leaf's tone picks a point on this ramp).
_LEAF_YELLOW = np.array([0.62, 0.50, 0.10], np.float32)
_LEAF_ORANGE = np.array([0.55, 0.24, 0.06], np.float32)
_LEAF_BROWN = np.array([0.22, 0.13, 0.06], np.float32)


def _snow_rgb(value: np.ndarray) -> np.ndarray:
    """Snow colour (N, 3) with a little relief shading from a texture value (N,) in [0, 1]."""
    return _SNOW[None, :] * (0.88 + 0.14 * value)[:, None]


def _footprint_sd(g: dict[str, np.ndarray], loc: dict[str, np.ndarray], idx=slice(None)):
    """Pixel footprint extent (N,) along a track's d (across) and s (along), metres."""
    ax, ay, bx, by = g["ax"][idx], g["ay"][idx], g["bx"][idx], g["by"][idx]
    tx, ty = loc["tx"][idx], loc["ty"][idx]
    f_d = np.maximum(np.abs(ax * ty - ay * tx) + np.abs(bx * ty - by * tx), 1e-4)
    f_s = np.maximum(np.abs(ax * tx + ay * ty) + np.abs(bx * tx + by * ty), 1e-4)
    return f_d, f_s


def _wet_stones(
    stones: np.ndarray, relief: np.ndarray, distance_m: np.ndarray, wetness: float, sky
) -> np.ndarray:
    """Wet ballast (N, 3): darker, more saturated stones whose tops reflect the sky.

    The reflection grows towards grazing view (Fresnel), so the far ballast looks glossier.
    """
    grey = stones.mean(axis=1, keepdims=True)
    wet = (grey + (stones - grey) * (1.0 + 0.6 * wetness)) * (1.0 - 0.3 * wetness)
    fresnel = 0.25 + 0.75 * _smoothstep(3.0, 40.0, distance_m)
    gloss = wetness * fresnel * _smoothstep(0.6, 0.9, relief)
    return np.clip(wet + 0.45 * gloss[:, None] * np.asarray(sky, np.float32)[None, :], 0.0, None)


def _embedded_bed(
    spec: SceneSpec,
    locals_: list[dict[str, np.ndarray]],
    near: np.ndarray,
    g: dict[str, np.ndarray],
    tex: _Textures,
    colour: np.ndarray,
    large: np.ndarray,
) -> np.ndarray:
    """Colour (M, 3) of the `near` ground points of an embedded (tram) track.

    Within `embed_half_m` of any track centre line the track-bed material replaces the
    surroundings: asphalt, cobbles (setts in rows across the track), block paving, lawn or cast
    concrete slabs with joints across the track and along it beside the rails.
    """
    ground = spec.ground
    xn, yn, fpn = g["x"][near], g["y"][near], g["footprint"][near]
    half = ground.embed_half_m
    band = np.zeros(len(near), np.float32)
    for loc in locals_:
        ad = np.where(loc["ok"][near], np.abs(loc["d"][near]), 1e3)
        band = np.maximum(band, 1.0 - _smoothstep(half - 0.03, half + 0.03, ad))
    main = locals_[0]
    s, d = main["s"][near], main["d"][near]
    kind = ground.embedded
    if kind == "asphalt":
        value = tex.lookup(texture("asphalt"), xn, yn, 2.5, fpn, slot=12)
    elif kind == "cobbles":
        value = tex.lookup(texture("cobbles"), d, s, 2.0, fpn, slot=12, rot=False)
    elif kind == "paving":
        value = tex.lookup(texture("paving"), d, s, 1.6, fpn, slot=12, rot=False)
    elif kind == "grass":
        blades = tex.lookup(texture("grass"), xn, yn, 0.7, fpn, slot=12)
        clumps = tex.lookup(texture("fine3"), xn, yn, 6.0, fpn, slot=13, smooth=True)
        value = 0.7 * blades + 0.3 * clumps
    else:  # concrete slabs
        f_d, f_s = _footprint_sd(g, main, near)
        period = 2.5 + 0.25 * (spec.texture_seed % 7)
        grain = tex.lookup(texture("fine2"), xn, yn, 2.0, fpn, slot=12)
        stain = tex.lookup(texture("fine1"), xn, yn, 6.0, fpn, slot=13, smooth=True)
        index = np.floor(s / period)
        own = np.modf(np.abs(np.sin(index * 78.233 + 1.3) * 43758.547))[0].astype(np.float32)
        across = _periodic_coverage(s, f_s, period, 0.0, 0.02)
        joint_d = 0.7175 + 0.07 + 0.3
        along = _interval_coverage(np.abs(d), f_d, joint_d, joint_d + 0.02)
        value = 0.5 + 0.25 * grain + 0.2 * own - 0.15 * _smoothstep(0.55, 0.8, stain)
        value = value * (1.0 - 0.65 * np.maximum(across, along))
    rgb = _ramp(ground.embed_dark, ground.embed_light, np.clip(value, 0.0, 1.0))
    rgb *= (0.88 + 0.24 * large)[:, None]
    return _lerp(colour, rgb, band)


def _paint_markings(markings, loc, g, colour: np.ndarray, large: np.ndarray) -> np.ndarray:
    """Lane lines and zebra crossings painted over ground colours (N, 3), in main-track (s, d)."""
    s, d = loc["s"], loc["d"]
    f_d, f_s = _footprint_sd(g, loc)
    paint = np.zeros(len(s), np.float32)
    half_w = markings.lane_width_m / 2.0
    for offset in markings.lane_offsets_m:
        line = _interval_coverage(d, f_d, offset - half_w, offset + half_w)
        if markings.dash_m > 0:
            period = markings.dash_m + markings.gap_m
            line *= _periodic_coverage(s, f_s, period, 0.0, markings.dash_m)
        paint = np.maximum(paint, line)
    stripe = markings.zebra_stripe_m
    for s0 in markings.zebra_s_m:
        along = _interval_coverage(s, f_s, s0, s0 + markings.zebra_length_m)
        if not along.any():
            continue
        bars = _periodic_coverage(d + markings.zebra_half_m, f_d, 2.0 * stripe, 0.0, stripe)
        bars *= _interval_coverage(d, f_d, -markings.zebra_half_m, markings.zebra_half_m)
        paint = np.maximum(paint, along * bars)
    # Paint wears off in patches (traffic), never quite to nothing.
    paint *= loc["ok"] * (0.75 + 0.25 * large)
    rgb = np.asarray(markings.colour, np.float32)[None, :] * (0.9 + 0.15 * large)[:, None]
    return _lerp(colour, rgb, paint)


def _leaf_litter(
    amount: float, g: dict[str, np.ndarray], tex: _Textures, large: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Fallen leaves over ground points: coverage (N,) in [0, 1) and colour (N, 3).

    Leaves gather in drifts (a smooth noise field against `amount`); far away the mip chain
    averages single leaves into a brown-orange tint of the right density.
    """
    x, y, fp = g["x"], g["y"], g["footprint"]
    cover = tex.lookup(texture("leaves"), x, y, 1.5, fp, slot=14)
    tone = tex.lookup(texture("leaves_tone"), x, y, 1.5, fp, slot=14)
    drift = tex.lookup(texture("fine0"), x, y, 9.0, fp, slot=15, smooth=True)
    density = _smoothstep(1.0 - amount, 1.3 - amount, 0.6 * drift + 0.4 * large)
    t = np.clip(tone / np.maximum(cover, 0.05), 0.0, 1.0)  # mean tone of the leaves seen
    rgb = _lerp(
        _lerp(np.broadcast_to(_LEAF_YELLOW, (len(x), 3)), _LEAF_ORANGE, np.clip(2 * t, 0, 1)),
        _LEAF_BROWN,
        np.clip(2 * t - 1, 0, 1),
    )
    return np.clip(cover * density, 0.0, 0.97), rgb


def _face_cov(phase: np.ndarray, f_s: np.ndarray, period: float, face: np.ndarray) -> np.ndarray:
    """Coverage of the sleeper near faces [period - face, period) (varying face width)."""
    half = 0.5 * f_s

    def integral(t: np.ndarray) -> np.ndarray:
        cycles = np.floor(t / period)
        rest = t - cycles * period
        return cycles * face + np.clip(rest - (period - face), 0.0, face)

    return np.clip((integral(phase + half) - integral(phase - half)) / f_s, 0.0, 1.0)


def _shade_sky(spec: SceneSpec, world: _World, dirs: np.ndarray, fx_px: float, tex: _Textures):
    """Colour (N, 3) and depth (N,) of rays that miss the ground; dirs (N, 3) unit vectors."""
    sky = spec.sky
    dz = dirs[:, 2]
    elevation = np.arcsin(np.clip(dz, -1.0, 1.0))
    azimuth = np.arctan2(dirs[:, 0], dirs[:, 1])
    t = np.sqrt(np.clip(elevation / (math.pi / 2.0), 0.0, 1.0))
    colour = _ramp(sky.horizon, sky.zenith, t.astype(np.float32))
    # Sun glow.
    cos_sun = dirs @ world.sun
    glow = np.exp((cos_sun - 1.0) * 12.0).astype(np.float32) * (
        0.35 if sky.sun_elevation_deg > -3 else 0
    )
    colour = colour + glow[:, None] * np.asarray(spec.lighting.sun_colour, np.float32) * 0.8
    # Clouds on a plane above the ground; their footprint grows towards the horizon.
    if sky.cloud_cover > 0.01:
        up = np.maximum(dz, 0.02)
        cxp, cyp = dirs[:, 0] / up, dirs[:, 1] / up
        fp = (1.0 / fx_px) / up**2
        n1 = tex.lookup(texture(f"noise{tex.noise_ids[2]}"), cxp, cyp, 6.0, fp, slot=3, rot=False)
        n2 = tex.lookup(
            texture(f"fine{tex.noise_ids[3] % 4}"), cxp, cyp, 2.0, fp, slot=4, rot=False
        )
        density = 0.7 * n1 + 0.3 * n2
        cover = sky.cloud_cover
        amount = _smoothstep(1.0 - cover - 0.05, 1.0 - cover + 0.3, density + 0.2 * cover)
        amount *= (1.0 - 0.5 * _smoothstep(0.6, 0.0, elevation)) if cover < 0.95 else 1.0
        shade = (0.75 + 0.35 * n2).astype(np.float32)
        cloud = np.asarray(sky.cloud_colour, np.float32)[None, :] * shade[:, None]
        colour = _lerp(colour, cloud, np.clip(amount, 0, 1).astype(np.float32))
    depth = np.full(len(dirs), np.inf, np.float32)
    # Distant hills and a tree line just above the horizon, as a function of azimuth.
    prof = noise_1d(spec.texture_seed % 1009 + 3)
    idx = ((azimuth / (2 * math.pi) + 0.5) * len(prof) * 2).astype(np.int64) % len(prof)
    if sky.hill_height_deg > 0:
        hill = math.radians(sky.hill_height_deg) * (0.55 + 0.45 * prof[idx])
        is_hill = (elevation < hill) & (elevation > -0.02)
        haze = np.asarray(sky.horizon, np.float32)
        hill_col = np.asarray(sky.hill_colour, np.float32)
        mix = (0.45 + 0.4 * (elevation / np.maximum(hill, 1e-6))).astype(np.float32)
        hill_rgb = hill_col + (haze - hill_col) * np.clip(1 - mix, 0, 0.7)[:, None]
        colour[is_hill] = hill_rgb[is_hill]
        depth[is_hill] = HILL_DEPTH_M
    if sky.treeline_height_deg > 0:
        prof2 = noise_1d(spec.texture_seed % 1013 + 5, beta=1.0)
        idx2 = ((azimuth / (2 * math.pi) + 0.5) * len(prof2) * 8).astype(np.int64) % len(prof2)
        trees = math.radians(sky.treeline_height_deg) * (0.6 + 0.5 * prof2[idx2] + 0.2 * prof[idx])
        is_tree = (elevation < trees) & (elevation > -0.02)
        colour[is_tree] = np.asarray(sky.treeline_colour, np.float32) * 1.1
        depth[is_tree] = TREELINE_DEPTH_M
    return colour, depth


def _material_colour(
    prim: _Prim,
    camera: Camera,
    u: np.ndarray,
    v: np.ndarray,
    depth_guess: float,
    scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour (h, w, 3) of a primitive over a pixel block with frame coords (u, v); and depth."""
    base = np.asarray(prim.colour, np.float32)
    h, w = u.shape
    origin, e1, e2 = prim.axes
    needs_plane = prim.material in (
        "paving",
        "concrete",
        "building",
        "panel",
    )
    if needs_plane:
        rays = camera.rays(u, v)
        denom = rays @ prim.normal
        denom = np.where(np.abs(denom) < 1e-9, 1e-9, denom)
        t = ((origin - camera.centre_world) @ prim.normal) / denom
        t = np.clip(t, 0.3, 1e6)
        points = camera.centre_world + t[..., None] * rays
        a = (points - origin) @ e1
        b = (points - origin) @ e2
        depth = t.astype(np.float32)
        fp = (t / camera.fx / scale).astype(np.float32)
    else:
        depth = np.full((h, w), depth_guess, np.float32)
        fp = np.full((h, w), depth_guess / camera.fx / scale, np.float32)
    flat = fp.ravel()
    if prim.material == "foliage":
        # Leaf clusters: noise in frame coordinates scaled to ~0.5 m at the object's distance.
        k = camera.fx / max(depth_guess, 1.0)  # frame px per metre
        leaf = texture("fine0").sample(
            u.ravel() / k * 512 / 4.0 + prim.seed % 512,
            v.ravel() / k * 512 / 4.0,
            flat * 512 / 4.0,
        )
        clump = texture("noise3").sample(
            u.ravel() / k * 256 / 12.0 + prim.seed % 256,
            v.ravel() / k * 256 / 12.0,
            flat * 256 / 12.0,
        )
        value = 0.35 + 0.9 * (0.65 * leaf + 0.35 * clump) ** 1.6
        return (base[None, :] * value[:, None]).reshape(h, w, 3), depth
    if prim.material in ("flat", "metal", "wood"):
        grain = texture("fine1").sample(u.ravel() * 0.7, v.ravel() * 0.7 + prim.seed, flat)
        value = 0.85 + 0.3 * grain
        return (base[None, :] * value[:, None]).reshape(h, w, 3), depth
    af, bf = a.ravel().astype(np.float32), b.ravel().astype(np.float32)
    if prim.material == "paving":
        slab = texture("fine2").sample(af * 512 / 3.0, bf * 512 / 3.0, flat * 512 / 3.0)
        joints = (
            1.0
            - 0.25 * _periodic_coverage(af, flat + 0.01, 0.6, 0.0, 0.02)
            - 0.25 * (_periodic_coverage(bf, flat + 0.01, 0.6, 0.0, 0.02))
        )
        value = (0.8 + 0.35 * slab) * joints
    elif prim.material == "building":
        wall = texture("fine2").sample(af * 512 / 6.0, bf * 512 / 6.0, flat * 512 / 6.0)
        win_a = _periodic_coverage(af, flat + 0.01, 3.2, 0.9, 2.3)
        win_b = _periodic_coverage(bf, flat + 0.01, 3.1, 1.0, 2.5) * (bf > 0.6)
        value = 0.85 + 0.25 * wall
        rgb = base[None, :] * value[:, None]
        glass = np.array([0.16, 0.18, 0.21], np.float32)[None, :] * (0.7 + 0.6 * wall[:, None])
        return _lerp(rgb, glass, win_a * win_b).reshape(h, w, 3), depth
    elif prim.material == "panel":
        wall = texture("fine2").sample(af * 512 / 4.0, bf * 512 / 4.0, flat * 512 / 4.0)
        joints = 1.0 - 0.4 * _periodic_coverage(af, flat + 0.01, 4.0, 0.0, 0.04)
        value = (0.8 + 0.3 * wall) * joints
    else:  # concrete
        stain = texture("fine1").sample(af * 512 / 6.0, bf * 512 / 1.5, flat * 512 / 4.0)
        grain = texture("fine2").sample(af * 512 / 2.0, bf * 512 / 2.0, flat * 512 / 2.0)
        value = 0.72 + 0.2 * stain + 0.2 * grain
    return (base[None, :] * value[:, None]).reshape(h, w, 3), depth


def _draw_objects(
    spec: SceneSpec,
    world: _World,
    grid: _Grid,
    image: np.ndarray,
    depth: np.ndarray,
    occluded: np.ndarray,
    light: dict[str, object],
    *,
    colour: bool = True,
) -> None:
    """Composite all primitives far -> near into image/depth/occluded (in place)."""
    import cv2

    camera = spec.camera
    h, w = occluded.shape
    u_all, v_all = grid.frame_coords()
    scale = 0.5 * (grid.sx + grid.sy)
    for prim in world.prims:
        if _outside_grid(camera, prim.vertices, grid):
            continue
        outline = _project_polygon(camera, _densify(prim.vertices, 25.0), grid)
        if outline is None:
            continue
        x0 = int(math.floor(outline[:, 0].min()))
        x1 = int(math.ceil(outline[:, 0].max())) + 1
        y0 = int(math.floor(outline[:, 1].min()))
        y1 = int(math.ceil(outline[:, 1].max())) + 1
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        contours = [outline]
        for hole in prim.holes:
            projected = _project_polygon(camera, _densify(hole, 25.0), grid)
            if projected is not None:
                contours.append(projected)
        alpha = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pts = [
            np.clip(np.round((c - [x0, y0]) * 16), -(2**26), 2**26).astype(np.int32)
            for c in contours
        ]
        cv2.fillPoly(alpha, pts, 255, lineType=cv2.LINE_AA, shift=4)
        if not alpha.any():
            continue
        a = alpha.astype(np.float32) / 255.0
        block_occ = a >= 0.5
        occluded[y0:y1, x0:x1] |= block_occ
        if not colour:
            continue
        key_depth = float(
            np.dot(prim.vertices.mean(axis=0) - camera.centre_world, camera.rotation[2])
        )
        rgb, pdepth = _material_colour(
            prim, camera, u_all[y0:y1, x0:x1], v_all[y0:y1, x0:x1], max(key_depth, 0.5), scale
        )
        sun = light["sun_rgb"]
        lambert = max(float(np.dot(prim.normal, world.sun)), 0.0)
        if prim.material == "foliage":
            lambert = 0.35 + 0.3 * lambert
        illum = np.asarray(light["ambient_rgb"], np.float32) + np.asarray(sun, np.float32) * lambert
        if light["headlight"] > 0:
            illum = (
                illum
                + light["headlight"]
                * fx.headlight_gain(
                    np.array([prim.vertices[:, 0].mean()]),
                    np.array([prim.vertices[:, 1].mean()]),
                    1.0,
                    half_angle_deg=14.0,
                )[0]
            )
        rgb = rgb * illum
        region = image[y0:y1, x0:x1]
        region += (rgb - region) * a[..., None]
        d_region = depth[y0:y1, x0:x1]
        d_region[block_occ] = pdepth[block_occ]


def _draw_wires(spec: SceneSpec, world: _World, grid: _Grid, image: np.ndarray, light) -> None:
    import cv2

    if not world.wires:
        return
    camera = spec.camera
    h, w = image.shape[:2]
    # One coverage layer per wire colour: drawing is cheap, compositing a full layer is not.
    layers: dict[tuple[float, float, float], np.ndarray] = {}
    for wire in world.wires:
        cam = (wire.points - camera.centre_world) @ camera.rotation.T
        keep = cam[:, 2] > 1.0
        if keep.sum() < 2:
            continue
        cam = cam[keep]
        x, y = camera.distort(cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2])
        cx, cy = camera.principal_point
        uv = grid.to_grid(np.stack([camera.fx * x + cx, camera.fy * y + cy], axis=1))
        inside = (uv[:, 0] > -w) & (uv[:, 0] < 2 * w) & (uv[:, 1] > -h) & (uv[:, 1] < 2 * h)
        if inside.sum() < 2:
            continue
        layer = layers.setdefault(wire.colour, np.zeros((h, w), np.uint8))
        pts = np.round(uv[inside] * 16).astype(np.int32)
        cv2.polylines(layer, [pts], False, int(255 * wire.alpha), 1, cv2.LINE_AA, shift=4)
    for colour, layer in layers.items():
        rows = np.flatnonzero(layer.any(axis=1))
        if len(rows) == 0:
            continue
        r0, r1 = rows[0], rows[-1] + 1
        a = (layer[r0:r1].astype(np.float32) / 255.0)[..., None]
        rgb = np.asarray(colour, np.float32) * np.asarray(light["ambient_rgb"], np.float32)
        image[r0:r1] += (rgb - image[r0:r1]) * a


def _shadow_layer(
    spec: SceneSpec, world: _World, grid: _Grid, polygons: tuple | None = None
) -> np.ndarray:
    """(h, w) float32 shadow strength in [0, 1] of ground polygons (default: the hard shadows)."""
    import cv2

    polygons = world.shadows if polygons is None else polygons
    sigma = max(0.8, 1.5 * 0.5 * (grid.sx + grid.sy))
    # Drawn on a border as wide as the blur reaches, so a window's shadow edges match the frame's.
    pad = int(math.ceil(3.0 * sigma)) + 1
    padded = _Grid(
        grid.x0,
        grid.y0,
        grid.sx,
        grid.sy,
        grid.width + 2 * pad,
        grid.height + 2 * pad,
        grid.margin + pad,
    )
    h, w = padded.height, padded.width
    layer = np.zeros((h, w), np.float32)
    for poly, strength in polygons:
        pts3 = np.concatenate([poly, np.zeros((len(poly), 1))], axis=1)
        if _outside_grid(spec.camera, pts3, padded):
            continue
        outline = _project_polygon(spec.camera, _densify(pts3, 10.0), padded)
        if outline is None:
            continue
        x0 = max(int(math.floor(outline[:, 0].min())), 0)
        y0 = max(int(math.floor(outline[:, 1].min())), 0)
        x1 = min(int(math.ceil(outline[:, 0].max())) + 1, w)
        y1 = min(int(math.ceil(outline[:, 1].max())) + 1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        canvas = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pts = np.round((outline - [x0, y0]) * 16).astype(np.int64).clip(-(2**26), 2**26)
        cv2.fillPoly(canvas, [pts.astype(np.int32)], 255, cv2.LINE_AA, shift=4)
        region = layer[y0:y1, x0:x1]
        np.maximum(region, canvas.astype(np.float32) * (strength / 255.0), out=region)
    if polygons:
        layer = cv2.GaussianBlur(layer, (0, 0), sigma)
    return np.ascontiguousarray(layer[pad : pad + grid.height, pad : pad + grid.width])


def _offframe_shade(spec: SceneSpec, tex, x, y, footprint) -> np.ndarray:
    """(N,) shadow strength at ground points (x, y) of the shade cast from outside the frame.

    Patches about 2-20 m across (a 100 m tile of smooth noise, thresholded with a soft edge),
    dappled where leaves let the sun through; `SceneSpec.lighting.offframe_shade` is the depth.
    The scale is a crop's: a 224 px crop along the track is often part in sun, part in shade.
    """
    field = tex.lookup(texture("noise5"), x, y, 100.0, footprint, slot=13, smooth=True)
    patch = _smoothstep(0.5, 0.56, field)
    gaps = tex.lookup(texture("fine0"), x, y, 9.0, footprint, slot=14, smooth=True)
    patch = patch * (1.0 - 0.6 * _smoothstep(0.6, 0.8, gaps))
    return (spec.lighting.offframe_shade * patch).astype(np.float32)


def _lighting(spec: SceneSpec, world: _World) -> dict[str, object]:
    lighting = spec.lighting
    sky = np.asarray(spec.sky.zenith, np.float32)
    ambient_tint = 0.8 + 0.2 * sky / max(float(sky.mean()), 1e-3)
    ambient = lighting.ambient * ambient_tint
    sun_strength = lighting.sun * max(float(world.sun[2]), 0.0) ** 0.5
    sun_rgb = sun_strength * np.asarray(lighting.sun_colour, np.float32)
    # Camera auto white balance: a blue sky fill plus a warm sun would turn grey ballast violet;
    # cameras correct most of that cast on the dominant (ground) illumination.
    white = ambient + sun_rgb * max(float(world.sun[2]), 0.0)
    balance = (float(white.mean()) / np.maximum(white, 1e-3)) ** 0.7
    return {
        "ambient_rgb": (ambient * balance).astype(np.float32),
        "sun_rgb": (sun_rgb * balance).astype(np.float32),
        "sun_flat": float(max(world.sun[2], 0.0)),
        "headlight": lighting.headlight_strength if lighting.headlights else 0.0,
    }


# ---- main entry points ------------------------------------------------------------------------
def _parse_window(spec: SceneSpec, window, out_size) -> tuple[tuple[float, ...], tuple[int, int]]:
    if window is None:
        window = (0.0, 0.0, float(spec.width), float(spec.height))
    if len(window) != 4:
        raise ValueError(f"window must be (x0, y0, x1, y1), got {window}")
    x0, y0, x1, y1 = (float(c) for c in window)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"window must have x1 > x0 and y1 > y0, got {window}")
    if out_size is None:
        out_size = (max(1, int(round(x1 - x0))), max(1, int(round(y1 - y0))))
    ow, oh = (int(out_size[0]), int(out_size[1]))
    if ow < 1 or oh < 1 or ow * oh > 64_000_000:
        raise ValueError(f"out_size must be positive and at most 64 Mpx, got {out_size}")
    return (x0, y0, x1, y1), (ow, oh)


def render(
    spec: SceneSpec,
    *,
    window: tuple[float, float, float, float] | None = None,
    out_size: tuple[int, int] | None = None,
    effects: bool = True,
) -> Rendered:
    """Render a scene, or a window of its frame, directly at the requested sampling.

    Args:
        spec: the scene.
        window: (x0, y0, x1, y1) frame px (floats allowed; x1, y1 exclusive); default the frame.
            It may extend beyond the frame.
        out_size: (w, h) output size; default the window size (1 output px per frame px).
        effects: False skips fog, tone, blur, vignetting, rain, noise and JPEG (clean albedo x
            light), which also makes a window exactly match the full frame.

    Returns:
        Rendered(image (h, w, 3) uint8, rail_mask (h, w) uint8 {0,1}, depth_m (h, w) float32).
    """
    (x0, y0, x1, y1), (ow, oh) = _parse_window(spec, window, out_size)
    sx, sy = ow / (x1 - x0), oh / (y1 - y0)
    if max(sx, sy) > 1.0 + 1e-6:
        # Upsampling a small window: render it at the frame's own resolution and resize, as a
        # crop of a real photograph is resized (blur, noise and JPEG blocks grow with it). The
        # rail mask is still exact at the output pixel centres.
        import cv2

        native = (max(1, int(round(x1 - x0))), max(1, int(round(y1 - y0))))
        base = _render_grid(spec, (x0, y0, x1, y1), native, effects)
        image = cv2.resize(base.image, (ow, oh), interpolation=cv2.INTER_LINEAR)
        depth = cv2.resize(base.depth_m, (ow, oh), interpolation=cv2.INTER_NEAREST)
        mask = _rail_mask_only(spec, _Grid(x0, y0, sx, sy, ow, oh, 0))
        return Rendered(image, mask, depth)
    return _render_grid(spec, (x0, y0, x1, y1), (ow, oh), effects)


def _rail_flags(world: _World, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Rail-mask test |d| <= gauge/2 + head of ground points for all tracks (no shading)."""
    flags = np.zeros(len(x), bool)
    locals_: list[dict[str, np.ndarray]] = []
    for f in world.fields:
        if f.spec.role == "parallel":
            loc = f.derived(locals_[f.spec.parent], f.spec.offset_m)
        else:
            loc = f.local(x, y)
        locals_.append(loc)
        flags |= loc["ok"] & (np.abs(loc["d"]) <= f.half_outer)
    return flags


def _occlusion(spec, world, grid) -> np.ndarray:
    """(grid.height, grid.width) bool: pixels covered by a vertical object (mast, pier, ...)."""
    occluded = np.zeros((grid.height, grid.width), bool)
    _draw_objects(
        spec,
        world,
        grid,
        np.zeros((1, 1, 3), np.float32),
        np.zeros((1, 1), np.float32),
        occluded,
        {},
        colour=False,
    )
    return occluded


def _rail_mask_only(spec: SceneSpec, grid: _Grid) -> np.ndarray:
    world = _world(spec)
    camera = spec.camera
    u, v = grid.frame_coords()
    rays = camera.rays(u, v).reshape(-1, 3)
    dz = rays[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dz < -1e-12, -camera.height_m / dz, np.inf)
    gi = np.flatnonzero(t < GROUND_FAR_M)
    rail = np.zeros(grid.height * grid.width, bool)
    if len(gi) and world.fields:
        x = (t[gi] * rays[gi, 0]).astype(np.float32)
        y = (t[gi] * rays[gi, 1]).astype(np.float32)
        rail[gi] = _rail_flags(world, x, y)
    occluded = _occlusion(spec, world, grid)
    return (rail.reshape(grid.height, grid.width) & ~occluded).astype(np.uint8)


def _render_grid(
    spec: SceneSpec,
    window: tuple[float, float, float, float],
    out_size: tuple[int, int],
    effects: bool,
) -> Rendered:
    (x0, y0, x1, y1), (ow, oh) = window, out_size
    world = _world(spec)
    camera = spec.camera
    sx, sy = ow / (x1 - x0), oh / (y1 - y0)
    sensor = spec.sensor
    margin = 0
    if effects:
        blur_frame = 3.0 * sensor.defocus_px + sensor.motion_px + 2.0
        zoom_frame = sensor.motion_zoom * math.hypot(spec.width, spec.height) / 2.0
        margin = int(math.ceil((blur_frame + zoom_frame) * max(sx, sy))) + 2
    grid = _Grid(x0, y0, sx, sy, ow + 2 * margin, oh + 2 * margin, margin)
    h, w = grid.height, grid.width
    u, v = grid.frame_coords()
    rays = camera.rays(u, v).reshape(-1, 3)
    dz = rays[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dz < -1e-12, -camera.height_m / dz, np.inf)
    is_ground = t < GROUND_FAR_M
    image = np.zeros((h * w, 3), np.float32)
    depth = np.full(h * w, np.inf, np.float32)
    rail = np.zeros(h * w, bool)
    tex = _Textures(spec)
    light = _lighting(spec, world)

    gi = np.flatnonzero(is_ground)
    if len(gi):
        rg = rays[gi]
        tg = t[gi]
        px = (tg * rg[:, 0]).astype(np.float32)
        py = (tg * rg[:, 1]).astype(np.float32)
        # Analytic pixel footprint on the ground: dP/du = t (c0 - d c0_z / d_z) / fx per frame px.
        cam_to_world = camera.rotation.T
        c0, c1 = cam_to_world[:, 0], cam_to_world[:, 1]
        inv_dz = 1.0 / rg[:, 2]
        ku = tg / (camera.fx * sx)
        kv = tg / (camera.fy * sy)
        ax = (ku * (c0[0] - rg[:, 0] * c0[2] * inv_dz)).astype(np.float32)
        ay = (ku * (c0[1] - rg[:, 1] * c0[2] * inv_dz)).astype(np.float32)
        bx = (kv * (c1[0] - rg[:, 0] * c1[2] * inv_dz)).astype(np.float32)
        by = (kv * (c1[1] - rg[:, 1] * c1[2] * inv_dz)).astype(np.float32)
        area = np.abs(ax * by - ay * bx)
        longest = np.maximum(np.hypot(ax, ay), np.hypot(bx, by))
        footprint = np.maximum(np.sqrt(area), 0.35 * longest)
        # Sorting by footprint makes every texture's mip-level groups contiguous (see sample).
        order = np.argsort(footprint, kind="stable")
        gi, tg = gi[order], tg[order]
        px, py, ax, ay, bx, by = (a[order] for a in (px, py, ax, ay, bx, by))
        g = {
            "x": px,
            "y": py,
            "ax": ax,
            "ay": ay,
            "bx": bx,
            "by": by,
            "footprint": footprint[order],
        }
        albedo, rail_g = _shade_ground(spec, world, g, tex)
        shadow = _shadow_layer(spec, world, grid).ravel()[gi]
        if world.leafy:
            # Sun through foliage: the shadow of trees and bushes has bright gaps (~0.5 m).
            leafy = _shadow_layer(spec, world, grid, world.leafy).ravel()[gi]
            gaps = tex.lookup(texture("fine0"), px, py, 6.0, g["footprint"], slot=15, smooth=True)
            shadow = np.maximum(shadow, leafy * (1.0 - 0.75 * _smoothstep(0.55, 0.75, gaps)))
        if spec.lighting.offframe_shade > 0 and _casts_shadows(spec, world.sun):
            shadow = np.maximum(shadow, _offframe_shade(spec, tex, px, py, g["footprint"]))
        if spec.ground.wetness > 0:
            albedo *= 1.0 - 0.35 * spec.ground.wetness
        illum = light["ambient_rgb"][None, :] * (1.0 - 0.25 * shadow[:, None])
        illum = (
            illum + light["sun_rgb"][None, :] * (light["sun_flat"] ** 0.5 * (1.0 - shadow))[:, None]
        )
        if light["headlight"] > 0:
            illum = illum + light["headlight"] * fx.headlight_gain(px, py, 1.0)[:, None]
        colour_g = albedo * illum
        for portal, tangent, _tunnel in world.tunnels:
            beyond = (px - portal[0]) * tangent[0] + (py - portal[1]) * tangent[1]
            dark = np.exp(-np.clip(beyond, 0, None) / 15.0) * 0.8 + 0.04
            colour_g *= np.where(beyond > 0, dark * 0.3, 1.0)[:, None].astype(np.float32)
        image[gi] = colour_g
        depth[gi] = tg
        rail[gi] = rail_g

    si = np.flatnonzero(~is_ground)
    if len(si):
        dirs = rays[si]
        dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        sky_rgb, sky_depth = _shade_sky(spec, world, dirs, camera.fx * sx, tex)
        lit = sky_depth < np.inf  # hills and trees are lit surfaces, the sky is a light source
        sky_light = float(np.clip(spec.lighting.ambient + spec.lighting.sun * 0.5, 0.05, 1.2))
        sky_rgb[lit] *= sky_light
        for portal, tangent, tunnel in world.tunnels:
            # Rays through the portal opening see the dark tunnel interior instead of sky.
            denom = dirs @ np.array([tangent[0], tangent[1], 0.0])
            centre = camera.centre_world
            with np.errstate(divide="ignore", invalid="ignore"):
                hit = ((portal - centre) @ np.array([tangent[0], tangent[1], 0.0])) / denom
            hit_pt = centre + hit[:, None] * dirs
            normal = np.array([tangent[1], -tangent[0], 0.0])
            lateral = (hit_pt - portal) @ normal
            inside = (
                (hit > 0)
                & (np.abs(lateral) < tunnel.half_width_m)
                & (hit_pt[:, 2] < tunnel.height_m)
            )
            sky_rgb[inside] = 0.02
            sky_depth[inside] = np.where(hit[inside] > 0, hit[inside] + 50.0, np.inf)
        image[si] = sky_rgb
        depth[si] = np.where(np.isinf(sky_depth), np.inf, sky_depth)

    image = image.reshape(h, w, 3)
    depth = depth.reshape(h, w)
    occluded = np.zeros((h, w), bool)
    _draw_objects(spec, world, grid, image, depth, occluded, light)
    _draw_wires(spec, world, grid, image, light)
    rail_mask = (rail.reshape(h, w) & ~occluded).astype(np.uint8)

    if effects:
        if spec.weather.mist > 0:
            image = _ground_mist(spec, image, depth, rays.reshape(h, w, 3))
        image = _apply_effects(spec, world, grid, image, depth, rays.reshape(h, w, 3))
    else:
        image = fx.to_uint8(image)
    m = margin
    return Rendered(
        np.ascontiguousarray(image[m : m + oh, m : m + ow]),
        np.ascontiguousarray(rail_mask[m : m + oh, m : m + ow]),
        np.ascontiguousarray(depth[m : m + oh, m : m + ow]),
    )


def _ground_mist(spec: SceneSpec, image: np.ndarray, depth: np.ndarray, rays) -> np.ndarray:
    """Blend towards the mist colour by the optical depth of a mist thinning out with height.

    Extinction is mist * exp(-z / H) per metre at height z; along a ray from the camera (height
    h) with unit direction z-component dz over a distance D it integrates to
    mist * exp(-h / H) * D * (exp(x) - 1) / x with x = -D dz / H, so rays down to the ground
    meet more mist than rays up into the sky (which see it only near the horizon).
    """
    weather = spec.weather
    norm = np.linalg.norm(rays, axis=2)
    distance = np.minimum(np.where(np.isinf(depth), 2000.0, depth * norm), 2000.0)
    dz = rays[..., 2] / norm
    height = weather.mist_height_m
    x = np.clip(-distance * dz / height, -60.0, 60.0)
    small = np.abs(x) < 1e-4
    factor = np.where(small, 1.0 + 0.5 * x, np.expm1(x) / np.where(small, 1.0, x))
    optical = weather.mist * math.exp(-spec.camera.height_m / height) * distance * factor
    transmission = np.exp(-optical).astype(np.float32)[..., None]
    mist = np.asarray(weather.mist_colour, np.float32)
    return image * transmission + mist * (1.0 - transmission)


def _apply_effects(
    spec: SceneSpec, world: _World, grid: _Grid, image: np.ndarray, depth: np.ndarray, rays
) -> np.ndarray:
    sensor = spec.sensor
    weather = spec.weather
    scale = 0.5 * (grid.sx + grid.sy)
    distance = depth * np.linalg.norm(rays, axis=2).astype(np.float32)
    # The sky itself fades to the fog colour only under dense fog (visibility < a few km).
    sky_distance = np.where(np.isinf(distance), 3000.0, distance)
    image = fx.fog(image, sky_distance, weather.fog_density, weather.fog_colour)
    if len(world.rain):
        image = fx.rain_streaks(
            image,
            world.rain,
            offset_xy=(
                grid.x0 - 0.5 - (grid.margin - 0.5) / grid.sx + 0.5 / grid.sx,
                grid.y0 - 0.5 - (grid.margin - 0.5) / grid.sy + 0.5 / grid.sy,
            ),
            scale=(grid.sx, grid.sy),
        )
    image = fx.gaussian_blur(image, sensor.defocus_px * scale)
    if sensor.motion_px > 0:
        image = fx.linear_motion_blur(image, sensor.motion_px * scale, sensor.motion_angle_deg)
    if sensor.motion_zoom > 0:
        camera = spec.camera
        focus = np.array([[camera.principal_point[0], camera.horizon_row()]])
        image = fx.zoom_blur(image, sensor.motion_zoom, tuple(grid.to_grid(focus)[0]))
    image = fx.exposure_gamma(np.clip(image, 0, None), sensor.exposure, sensor.gamma)
    image = fx.tone_contrast(image, sensor.contrast)
    image = fx.colour_cast(image, sensor.colour_gain, sensor.saturation)
    u, v = grid.frame_coords()
    image = fx.vignette(image, sensor.vignette, u, v, (spec.width, spec.height))
    image = fx.to_uint8(image)
    seed_words = [
        spec.seed,
        *(
            int(round(c * 64)) & 0xFFFFFFFF
            for c in (grid.x0, grid.y0, grid.sx * 1e3, grid.sy * 1e3)
        ),
    ]
    rng = np.random.default_rng(seed_words)
    # A downscaled render averages 1/scale^2 sensor pixels per output pixel: less noise.
    noise_scale = min(1.0, math.sqrt(grid.sx * grid.sy))
    # Dark scenes are shot at high sensor gain: the read noise grows as the light falls.
    light_level = spec.lighting.ambient + spec.lighting.sun
    noise_scale *= float(np.clip(0.7 / max(light_level, 0.05), 1.0, 3.5))
    image = fx.sensor_noise(
        image, rng, sensor.noise_sigma * noise_scale, sensor.shot_noise * noise_scale**2
    )
    image = fx.unsharp_mask(image, sensor.sharpen, scale)  # in-camera, at 1 frame px
    if sensor.jpeg_quality:
        # Align the 8x8 (16x16 for chroma) JPEG blocks to the frame grid when sampling 1:1, so a
        # window shows the same block artefacts as the full frame.
        pad_x = pad_y = 0
        if abs(grid.sx - 1.0) < 1e-9 and abs(grid.sy - 1.0) < 1e-9:
            pad_x = int(round(grid.x0 - grid.margin)) % 16
            pad_y = int(round(grid.y0 - grid.margin)) % 16
        padded = np.pad(image, ((pad_y, 0), (pad_x, 0), (0, 0)), mode="edge")
        image = fx.jpeg(padded, sensor.jpeg_quality)[pad_y:, pad_x:]
    return image


def rail_pairs(spec: SceneSpec) -> list[RailPair]:
    """RailSem19-style rail polyline pairs (frame coordinates, near -> far, visible part).

    Points hidden by objects (bridge piers, platforms in front of a curving track) are dropped
    and the longest visible run is kept.
    """
    world = _world(spec)
    if not world.fields:
        return []
    grid = _Grid(0.0, 0.0, 1.0, 1.0, spec.width, spec.height, 0)
    occluded = _occlusion(spec, world, grid)
    pairs = []
    for field_ in world.fields:
        left, right = project_rail_pair(spec.camera, field_.track, occlusion=occluded)
        if len(left) >= 2:
            pairs.append(RailPair(left, right, field_.spec.role == "main"))
    return pairs
