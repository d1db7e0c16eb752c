"""SceneSpec: every random choice of one railway scene, drawn from a single seed.

`sample_scene(seed)` draws the camera, the tracks (straight, curved, parallel, switches, embedded
tram track), ground and ballast materials, surroundings (platforms, bridges, tunnels, trees,
bushes, fences, catenary masts, buildings), sky, weather, lighting and sensor effects from one
`np.random.Generator(seed)` into a frozen, JSON-serialisable spec. `core.world.render` turns a
spec into pixels; the spec alone is the JSON record of the scene.

Positions of objects are given in the main track's coordinates (arc length `s_m` along its
centre line and signed lateral offset `lateral_m`, positive right), so they follow its curves.
Colours are linear-ish RGB triples in [0, 1].
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from dataclasses import dataclass, field

import numpy as np

from core.geometry.camera import Camera
from core.geometry.track import Segment, Track

Colour = tuple[float, float, float]

SURFACES = ("grass", "dry_grass", "soil", "sand", "snow", "asphalt", "brick", "cobbles")
TIMES_OF_DAY = ("day", "overcast", "dusk", "night")
SLEEPERS = ("concrete", "wood", "none")
TRACK_ROLES = ("main", "parallel", "diverging")
# Tram track flush with a road or lawn: "" is ballasted track; the others name the track-bed
# material between and beside the rails.
EMBEDDED_SURFACES = ("", "asphalt", "cobbles", "paving", "grass", "concrete")
WORLD_STYLES = ("train", "heldout")
# What the "heldout" world style draws and the "train" style never does (docs/DESIGN.md): one
# ballast palette, one embedded-track surface and one weather.
HELDOUT_BALLAST = "limestone"
HELDOUT_EMBEDDED = "concrete"
HELDOUT_WEATHER = "drizzle_mist"
BEHIND_CAMERA_M = (
    8.0  # the main track starts this far behind the camera so the near field is covered
)


@dataclass(frozen=True, slots=True)
class TrackSpec:
    """One track and its appearance.

    Attributes:
        role: "main" (the camera's track), "parallel" (an offset copy of `parent`) or "diverging"
            (leaves `parent` at `start_s_m` with `segments`, as through a switch).
        segments: centre-line pieces (main, diverging); empty for parallel tracks.
        parent: index of the track this one derives from (-1 for the main track).
        offset_m: parallel only: lateral offset from the parent, metres, positive right.
        start_s_m: diverging only: arc length on the parent where the track leaves it.
        start_x_m: main only: lateral position of the centre line at its start.
        sleeper: "concrete", "wood" or "none" (embedded tram track).
        sleeper_spacing_m, sleeper_width_m, sleeper_phase_m: sleeper layout along the track.
        rail_shine: 0 (rusty, unused) .. 1 (polished running band).
        ballast_cover: 0 (sleepers fully visible) .. 1 (mostly buried in ballast).
    """

    role: str = "main"
    segments: tuple[Segment, ...] = ()
    parent: int = -1
    offset_m: float = 0.0
    start_s_m: float = 0.0
    start_x_m: float = 0.0
    sleeper: str = "concrete"
    sleeper_spacing_m: float = 0.6
    sleeper_width_m: float = 0.26
    sleeper_phase_m: float = 0.0
    rail_shine: float = 0.8
    ballast_cover: float = 0.3

    def __post_init__(self) -> None:
        if self.role not in TRACK_ROLES:
            raise ValueError(f"track role must be one of {TRACK_ROLES}, got {self.role!r}")
        if self.sleeper not in SLEEPERS:
            raise ValueError(f"sleeper must be one of {SLEEPERS}, got {self.sleeper!r}")
        if self.role != "parallel" and not self.segments:
            raise ValueError(f"a {self.role} track needs segments")


@dataclass(frozen=True, slots=True)
class RoadMarkings:
    """Paint on an asphalt road, in main-track coordinates (metres).

    Attributes:
        lane_offsets_m: lateral positions of lane lines (signed, positive right of the main track).
        lane_width_m: line width.
        dash_m, gap_m: dash and gap lengths along the track (dash_m = 0: solid lines).
        zebra_s_m: arc lengths where a zebra crossing starts (it spans `zebra_length_m` along s).
        zebra_length_m: crossing length along the track (the stripe length).
        zebra_half_m: lateral half-extent of the crossing about the main track.
        zebra_stripe_m: stripe width (gaps are as wide), across the track.
        colour: paint colour (white or yellow), linear-ish RGB.
    """

    lane_offsets_m: tuple[float, ...] = ()
    lane_width_m: float = 0.12
    dash_m: float = 0.0
    gap_m: float = 0.0
    zebra_s_m: tuple[float, ...] = ()
    zebra_length_m: float = 4.0
    zebra_half_m: float = 8.0
    zebra_stripe_m: float = 0.5
    colour: Colour = (0.88, 0.88, 0.85)

    @property
    def any(self) -> bool:
        return bool(self.lane_offsets_m or self.zebra_s_m)


@dataclass(frozen=True, slots=True)
class GroundSpec:
    """Ground materials: surroundings, ballast bed and (for tram track) the embedding surface.

    Attributes:
        surface: surroundings material, one of SURFACES.
        surface_dark, surface_light: colour ramp applied to the surface texture.
        ballast_dark, ballast_light: colour ramp applied to the gravel texture.
        ballast_stone_m: apparent stone size (scales the gravel texture), metres.
        ballast_shoulder_m: lateral half-width of the ballast bed beyond the outer tracks.
        dirt_between: 0..1 brown/dark soiling between and around the rails.
        embedded: "" (ballasted track) or one of EMBEDDED_SURFACES: the track-bed material of a
            tram track flush with the road ("concrete" = cast slabs, "paving" = block paving,
            "grass" = lawn track).
        snow_cover: 0..1 snow lying on ballast, sleepers and (in patches) the surroundings; on a
            non-snow surface it is patchy old snow.
        wetness: 0..1 darker, glossier ground after rain.
        texture_angle_deg: rotation of world-space textures (breaks alignment with the track).
        ballast_kind: name of the ballast palette (BALLAST_NAMES or HELDOUT_BALLAST).
        embed_half_m: embedded track only: half-width of the track-bed strip about each track's
            centre line, metres (the surroundings surface lies beyond it).
        embed_dark, embed_light: colour ramp of the embedded track-bed material.
        leaves: 0..1 fallen-leaf litter on the ground, ballast and sleepers (never on rail heads).
        overgrowth: 0..1 weeds and grass growing through the ballast, densest between the rails.
        markings: road paint (lane lines, zebra crossings) on asphalt.
    """

    surface: str = "grass"
    surface_dark: Colour = (0.10, 0.16, 0.06)
    surface_light: Colour = (0.42, 0.50, 0.25)
    ballast_dark: Colour = (0.22, 0.22, 0.22)
    ballast_light: Colour = (0.68, 0.66, 0.63)
    ballast_stone_m: float = 0.045
    ballast_shoulder_m: float = 2.1
    dirt_between: float = 0.3
    embedded: str = ""
    snow_cover: float = 0.0
    wetness: float = 0.0
    texture_angle_deg: float = 0.0
    ballast_kind: str = "granite"
    embed_half_m: float = 1.3
    embed_dark: Colour = (0.12, 0.12, 0.13)
    embed_light: Colour = (0.40, 0.39, 0.38)
    leaves: float = 0.0
    overgrowth: float = 0.0
    markings: RoadMarkings = field(default_factory=RoadMarkings)

    def __post_init__(self) -> None:
        if self.surface not in SURFACES:
            raise ValueError(f"surface must be one of {SURFACES}, got {self.surface!r}")
        if self.embedded not in EMBEDDED_SURFACES:
            raise ValueError(f"embedded must be one of {EMBEDDED_SURFACES}, got {self.embedded!r}")
        for name in ("snow_cover", "wetness", "leaves", "overgrowth"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True, slots=True)
class SkySpec:
    """Sky and horizon.

    Attributes:
        zenith, horizon: sky colours straight up and at the horizon.
        cloud_cover: 0 (clear) .. 1 (overcast).
        cloud_colour: colour of lit cloud.
        hill_height_deg: amplitude of distant hills above the horizon, degrees.
        hill_colour: hazy colour of the hills.
        treeline_height_deg: distant tree line height above the horizon, degrees (0 = none).
        treeline_colour: its colour.
        sun_azimuth_deg: sun direction from +Y, positive towards +X.
        sun_elevation_deg: sun above the horizon (negative after sunset).
    """

    zenith: Colour = (0.30, 0.48, 0.80)
    horizon: Colour = (0.75, 0.82, 0.90)
    cloud_cover: float = 0.3
    cloud_colour: Colour = (0.95, 0.95, 0.96)
    hill_height_deg: float = 1.0
    hill_colour: Colour = (0.45, 0.52, 0.58)
    treeline_height_deg: float = 0.4
    treeline_colour: Colour = (0.18, 0.24, 0.16)
    sun_azimuth_deg: float = 40.0
    sun_elevation_deg: float = 35.0


@dataclass(frozen=True, slots=True)
class LightingSpec:
    """Illumination.

    Attributes:
        time_of_day: one of TIMES_OF_DAY.
        ambient: sky (shadowed) illumination, relative.
        sun: direct sunlight on top of ambient (0 under overcast sky).
        sun_colour: tint of direct light.
        headlights: the train's headlights light the track ahead (dusk and night).
        headlight_strength: their brightness relative to daylight.
        offframe_shade: 0..1 depth of the soft-edged patches of shade, metres across, that trees,
            buildings and bridges outside the frame (beside and behind the camera) and broken
            cloud lay over the ground and the track in sunshine (0 = none).
    """

    time_of_day: str = "day"
    ambient: float = 0.55
    sun: float = 0.6
    sun_colour: Colour = (1.0, 0.97, 0.9)
    headlights: bool = False
    headlight_strength: float = 0.0
    offframe_shade: float = 0.0

    def __post_init__(self) -> None:
        if self.time_of_day not in TIMES_OF_DAY:
            raise ValueError(f"time_of_day must be one of {TIMES_OF_DAY}, got {self.time_of_day!r}")
        if not 0.0 <= self.offframe_shade <= 1.0:
            raise ValueError(f"offframe_shade must be in [0, 1], got {self.offframe_shade}")


@dataclass(frozen=True, slots=True)
class WeatherSpec:
    """Atmosphere.

    Attributes:
        fog_density: extinction per metre (visibility ~ 3 / density); always > 0 for haze.
        fog_colour: colour the far field fades to.
        rain: 0..1 rain streak density.
        rain_angle_deg: streak slant from vertical.
        rain_seed: seed of the streak pattern (frame coordinates).
        condition: "" (whatever the numbers say) or HELDOUT_WEATHER ("drizzle_mist": fine
            drizzle, wet ground and a ground mist; the "train" world style never draws it).
        mist: extinction per metre of a ground mist at ground level (0 = none); it thins out
            with height as exp(-z / mist_height_m), so the far track fades while the sky stays.
        mist_height_m: scale height of the mist, metres.
        mist_colour: colour the mist fades to.
    """

    fog_density: float = 2e-4
    fog_colour: Colour = (0.75, 0.80, 0.86)
    rain: float = 0.0
    rain_angle_deg: float = 8.0
    rain_seed: int = 0
    condition: str = ""
    mist: float = 0.0
    mist_height_m: float = 3.0
    mist_colour: Colour = (0.78, 0.80, 0.82)

    def __post_init__(self) -> None:
        if self.condition not in ("", HELDOUT_WEATHER):
            raise ValueError(f"condition must be '' or {HELDOUT_WEATHER!r}, got {self.condition!r}")
        if self.mist < 0 or self.mist_height_m <= 0:
            raise ValueError("mist must be >= 0 and mist_height_m > 0")


@dataclass(frozen=True, slots=True)
class SensorSpec:
    """Camera response and image degradations (all in frame pixels where a length).

    Attributes:
        exposure: linear gain before the tone curve.
        gamma: tone-curve exponent applied to [0, 1] intensities.
        contrast: slope of the picture style's tone curve about mid-grey (1 = unchanged, > 1
            punchy, < 1 flat); see `core.world.effects.tone_contrast`.
        sharpen: in-camera unsharp-mask amount (0 = none) at a radius of 1 frame px.
        colour_gain: per-channel white-balance gains (a colour cast).
        saturation: 1 = unchanged.
        vignette: 0..1 corner darkening.
        defocus_px: Gaussian blur sigma.
        motion_zoom: radial (zoom) blur strength as a fraction of the distance to the focus.
        motion_px: linear motion blur length; motion_angle_deg its direction.
        noise_sigma: Gaussian read noise, in 0..255 units.
        shot_noise: Poisson-like noise gain (variance proportional to intensity).
        jpeg_quality: 0 = no JPEG round trip, else 1..100.
    """

    exposure: float = 1.0
    gamma: float = 1.0
    colour_gain: Colour = (1.0, 1.0, 1.0)
    saturation: float = 1.0
    vignette: float = 0.2
    defocus_px: float = 0.6
    motion_zoom: float = 0.0
    motion_px: float = 0.0
    motion_angle_deg: float = 0.0
    noise_sigma: float = 1.5
    shot_noise: float = 0.5
    jpeg_quality: int = 0
    contrast: float = 1.0
    sharpen: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be 0 (off) or 1..100, got {self.jpeg_quality}")
        if self.contrast <= 0 or self.sharpen < 0:
            raise ValueError(
                f"need contrast > 0 and sharpen >= 0, got {self.contrast}, {self.sharpen}"
            )


# ---- objects, placed in main-track coordinates -------------------------------------------------
@dataclass(frozen=True, slots=True)
class Mast:
    """Catenary mast (steel or concrete) with a cantilever arm reaching over `arm_to_m`."""

    s_m: float
    lateral_m: float
    height_m: float = 7.5
    width_m: float = 0.3
    colour: Colour = (0.35, 0.36, 0.37)
    arm_to_m: float = 0.0
    kind: str = "mast"


@dataclass(frozen=True, slots=True)
class Pole:
    """Wooden utility pole."""

    s_m: float
    lateral_m: float
    height_m: float = 8.0
    width_m: float = 0.25
    colour: Colour = (0.25, 0.19, 0.13)
    kind: str = "pole"


@dataclass(frozen=True, slots=True)
class Platform:
    """Passenger platform along the track; its edge faces the track at `edge_lateral_m`."""

    s_start_m: float
    s_end_m: float
    edge_lateral_m: float
    height_m: float = 0.76
    width_m: float = 6.0
    colour: Colour = (0.55, 0.54, 0.52)
    face_colour: Colour = (0.45, 0.44, 0.42)
    line_colour: Colour = (0.95, 0.9, 0.3)
    line_offset_m: float = 0.6
    kind: str = "platform"


@dataclass(frozen=True, slots=True)
class Bridge:
    """Road bridge crossing over the tracks at arc length `s_m`."""

    s_m: float
    clearance_m: float = 6.5
    thickness_m: float = 1.4
    half_span_m: float = 25.0
    pier_lateral_m: float = 9.0
    colour: Colour = (0.52, 0.51, 0.49)
    kind: str = "bridge"


@dataclass(frozen=True, slots=True)
class Tunnel:
    """Tunnel portal at arc length `s_m`: a hillside with an arched opening over the tracks."""

    s_m: float
    half_width_m: float = 5.0
    height_m: float = 7.0
    centre_lateral_m: float = 0.0
    colour: Colour = (0.45, 0.43, 0.40)
    hill_colour: Colour = (0.20, 0.27, 0.15)
    kind: str = "tunnel"


@dataclass(frozen=True, slots=True)
class TreeLine:
    """A band of trees along the track at `lateral_m` from arc length s_start_m to s_end_m."""

    lateral_m: float
    s_start_m: float
    s_end_m: float
    height_m: float = 12.0
    colour: Colour = (0.13, 0.20, 0.10)
    seed: int = 0
    kind: str = "treeline"


@dataclass(frozen=True, slots=True)
class Bush:
    """A bush (billboard blob) near the track."""

    s_m: float
    lateral_m: float
    width_m: float = 1.5
    height_m: float = 1.2
    colour: Colour = (0.16, 0.24, 0.10)
    seed: int = 0
    kind: str = "bush"


@dataclass(frozen=True, slots=True)
class Fence:
    """Fence along the track: "posts" (posts and wires) or "wall" (noise barrier)."""

    lateral_m: float
    s_start_m: float
    s_end_m: float
    height_m: float = 1.6
    style: str = "posts"
    colour: Colour = (0.40, 0.40, 0.38)
    kind: str = "fence"


@dataclass(frozen=True, slots=True)
class Building:
    """A box building beside the track (front face parallel to the track)."""

    s_m: float
    lateral_m: float
    length_m: float = 20.0
    depth_m: float = 10.0
    height_m: float = 10.0
    colour: Colour = (0.55, 0.45, 0.38)
    kind: str = "building"


SceneObject = Mast | Pole | Platform | Bridge | Tunnel | TreeLine | Bush | Fence | Building
OBJECT_TYPES: dict[str, type] = {
    cls.__dataclass_fields__["kind"].default: cls
    for cls in (Mast, Pole, Platform, Bridge, Tunnel, TreeLine, Bush, Fence, Building)
}


@dataclass(frozen=True, slots=True)
class Catenary:
    """Overhead wires above each listed track (empty `over_tracks`: not electrified)."""

    over_tracks: tuple[int, ...] = ()
    contact_height_m: float = 5.5
    messenger_height_m: float = 6.8
    colour: Colour = (0.12, 0.12, 0.12)


@dataclass(frozen=True, slots=True)
class SceneSpec:
    """Everything needed to render one scene; JSON round-trips exactly.

    Attributes:
        seed: the seed it was drawn from (also seeds per-pixel noise).
        width, height: frame size in px.
        camera: the camera on the main track.
        tracks: track 0 is the main track (the camera's); may be empty (no track in view).
        ground, sky, lighting, weather, sensor: see their classes.
        objects: vertical things (masts, platforms, bridges, trees, ...).
        catenary: overhead wires.
        texture_seed: selects noise tiles and offsets for the textures.
        style: the world style it was drawn in, one of WORLD_STYLES ("heldout" draws the held-out
            ballast palette, embedded surface and weather; see `sample_scene`).
    """

    seed: int
    width: int
    height: int
    camera: Camera
    tracks: tuple[TrackSpec, ...]
    ground: GroundSpec = field(default_factory=GroundSpec)
    sky: SkySpec = field(default_factory=SkySpec)
    lighting: LightingSpec = field(default_factory=LightingSpec)
    weather: WeatherSpec = field(default_factory=WeatherSpec)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    objects: tuple[SceneObject, ...] = ()
    catenary: Catenary = field(default_factory=Catenary)
    texture_seed: int = 0
    style: str = "train"

    def __post_init__(self) -> None:
        if self.style not in WORLD_STYLES:
            raise ValueError(f"style must be one of {WORLD_STYLES}, got {self.style!r}")
        if (self.camera.width, self.camera.height) != (self.width, self.height):
            raise ValueError("camera size must equal the scene size")
        for i, track in enumerate(self.tracks):
            if (i == 0) != (track.role == "main"):
                raise ValueError("track 0, and only track 0, must have role 'main'")
            if i > 0 and not 0 <= track.parent < i:
                raise ValueError(f"track {i}: parent must be an earlier track, got {track.parent}")

    @property
    def has_track(self) -> bool:
        return bool(self.tracks)

    def to_json(self) -> dict:
        """Plain-JSON dict (numbers, strings, lists); `from_json` rebuilds an equal spec.

        Besides the fields it holds `"centrelines"`: each track's centre line every 5 m (world
        metres), for readers who want the geometry without rebuilding segments.
        """
        record = _to_plain(self)
        record["centrelines"] = [
            np.round(t.centreline_xy[::10], 3).tolist() for t in build_tracks(self)
        ]
        return record

    @classmethod
    def from_json(cls, record: dict) -> SceneSpec:
        record = {k: v for k, v in record.items() if k != "centrelines"}
        return _from_plain(cls, record)


# ---- JSON plumbing ----------------------------------------------------------------------------
def _to_plain(value: object) -> object:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        if isinstance(value, Camera):
            return value.to_json()
        return {f.name: _to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_to_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


@functools.cache
def _hints(cls: type) -> dict[str, object]:
    return typing.get_type_hints(cls)


def _from_plain(cls: type, record: dict) -> object:
    if not isinstance(record, dict):
        raise ValueError(f"{cls.__name__}: expected an object, got {type(record).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(record) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}; allowed {sorted(names)}")
    hints = _hints(cls)
    return cls(**{k: _convert(hints[k], v) for k, v in record.items()})


def _convert(hint: object, value: object) -> object:
    origin = typing.get_origin(hint)
    if hint is Camera:
        return Camera.from_json(value)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _from_plain(hint, value)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v) for v in value)
        return tuple(_convert(a, v) for a, v in zip(args, value, strict=True))
    if hint == SceneObject or origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        kind = value.get("kind") if isinstance(value, dict) else None
        if kind not in OBJECT_TYPES:
            raise ValueError(f"unknown object kind {kind!r}; allowed {sorted(OBJECT_TYPES)}")
        return _from_plain(OBJECT_TYPES[kind], value)
    if hint is float:
        return float(value)
    if hint is int:
        return int(value)
    return value


# ---- geometry from a spec ---------------------------------------------------------------------
@functools.lru_cache(maxsize=16)
def build_tracks(spec: SceneSpec) -> tuple[Track, ...]:
    """World-frame `Track`s of a spec (cached; the spec is frozen and hashable)."""
    tracks: list[Track] = []
    for track_spec in spec.tracks:
        common = {"sleeper_spacing_m": track_spec.sleeper_spacing_m}
        if track_spec.role == "main":
            track = Track.from_segments(
                track_spec.segments,
                start_xy=(track_spec.start_x_m, -BEHIND_CAMERA_M),
                step_m=0.5,
                **common,
            )
        elif track_spec.role == "parallel":
            track = Track(tracks[track_spec.parent].offset_line(track_spec.offset_m), **common)
        else:
            parent = tracks[track_spec.parent]
            s = parent.arc_length
            x0 = float(np.interp(track_spec.start_s_m, s, parent.centreline_xy[:, 0]))
            y0 = float(np.interp(track_spec.start_s_m, s, parent.centreline_xy[:, 1]))
            tan = parent.tangents
            heading = math.degrees(
                math.atan2(
                    float(np.interp(track_spec.start_s_m, s, tan[:, 0])),
                    float(np.interp(track_spec.start_s_m, s, tan[:, 1])),
                )
            )
            track = Track.from_segments(
                track_spec.segments,
                start_xy=(x0, y0),
                start_heading_deg=heading,
                step_m=0.5,
                **common,
            )
        tracks.append(track)
    return tuple(tracks)


def main_track_frame(spec: SceneSpec) -> Track:
    """The track whose (s, lateral) coordinates place the objects (main, or a virtual straight)."""
    tracks = build_tracks(spec)
    if tracks:
        return tracks[0]
    return Track.from_segments([Segment.straight(2500.0)], start_xy=(0.0, -BEHIND_CAMERA_M))


# ---- sampling -----------------------------------------------------------------------------------
def _colour(rng: np.random.Generator, base: Colour, spread: float) -> Colour:
    jitter = rng.normal(0.0, spread, 3) + rng.normal(0.0, spread)
    return tuple(float(np.clip(b + j, 0.0, 1.0)) for b, j in zip(base, jitter, strict=True))


def _sample_camera(rng: np.random.Generator, width: int, height: int, embedded: bool) -> Camera:
    scale = width / 1920.0
    # Log-uniform focal length: wide shunting/tram cameras to the paper's long zoom.
    fx_range = (900.0, 2200.0) if embedded else (1000.0, 4500.0)
    fx = float(np.exp(rng.uniform(*np.log(fx_range)))) * scale
    fy = fx * float(rng.uniform(0.995, 1.005))
    cx = (width - 1) / 2.0 + float(rng.normal(0.0, 0.01 * width))
    cy = (height - 1) / 2.0 + float(rng.normal(0.0, 0.01 * height))
    horizon_row = float(rng.uniform(0.25, 0.55)) * height
    pitch = math.degrees(math.atan2(cy - horizon_row, fy))
    k1 = float(rng.uniform(-0.12, 0.02)) if fx < 1500 * scale else float(rng.uniform(-0.02, 0.01))
    return Camera(
        width=width,
        height=height,
        fx=round(fx, 3),
        fy=round(fy, 3),
        cx=round(cx, 3),
        cy=round(cy, 3),
        k1=round(k1, 4),
        k2=0.0,
        # Tram and low-floor cabs to a roof mount: how much of a crop is track depends on it
        # (the track's width per image row below the horizon is gauge / height).
        height_m=round(float(rng.uniform(*((1.7, 3.0) if embedded else (1.7, 4.0)))), 3),
        pitch_deg=round(pitch, 4),
        yaw_deg=round(float(rng.normal(0.0, 0.5)), 4),
        roll_deg=round(float(rng.normal(0.0, 0.4)), 4),
    )


def _sample_main_segments(
    rng: np.random.Generator, total_m: float, min_radius_m: float = 120.0
) -> tuple[Segment, ...]:
    """Centre line of the main track: straight, one curve, an S-curve or starting in a curve.

    Curve radii are log-uniform from `min_radius_m` (main lines go down to ~150 m, sidings and
    stations less, tram streets to ~25 m) to 3 km; a tight curve carries the track out of the
    side of a crop, as it does in real footage.
    """
    segments: list[Segment] = []
    used = 0.0
    heading = 0.0  # radians turned so far; kept within +-55 deg so the track stays ahead
    style = rng.choice(["straight", "curve", "s_curve", "start_in_curve"], p=[0.25, 0.4, 0.15, 0.2])
    if style == "straight":
        return (Segment.straight(total_m),)

    def add_curve(radius: float, max_turn: float) -> None:
        nonlocal used, heading
        k = 1.0 / radius
        # Transitions shorten with the radius (a 30 m easing into a 25 m tram curve would turn
        # the track round on its own).
        ease = min(float(rng.uniform(30.0, 120.0)), 0.35 * abs(radius))
        turn_left = max_turn - abs(heading) if np.sign(radius) == np.sign(heading) else max_turn
        arc = float(np.clip(rng.uniform(0.15, 0.8) * abs(radius), 20.0, None))
        arc = min(arc, max(turn_left * abs(radius) - ease * 1.0, 10.0))
        segments.extend(
            [
                Segment.transition(ease, 0.0, k),
                Segment.arc(arc, radius),
                Segment.transition(ease, k, 0.0),
            ]
        )
        used += 2 * ease + arc
        heading += k * (arc + ease)

    if style == "start_in_curve":
        radius = float(np.exp(rng.uniform(np.log(min_radius_m), np.log(1500.0))))
        radius *= rng.choice([-1, 1])
        arc = float(rng.uniform(40.0, 300.0))
        arc = min(arc, 0.6 * abs(radius))
        ease = min(float(rng.uniform(30.0, 100.0)), 0.35 * abs(radius))
        segments += [Segment.arc(arc, radius), Segment.transition(ease, 1.0 / radius, 0.0)]
        used += arc + ease
        heading += (arc + ease / 2) / radius
    else:
        lead = float(rng.choice([rng.uniform(0.0, 60.0), rng.uniform(60.0, 500.0)]))
        segments.append(Segment.straight(BEHIND_CAMERA_M + lead))
        used += BEHIND_CAMERA_M + lead
        radius = float(np.exp(rng.uniform(np.log(min_radius_m), np.log(3000.0))))
        radius *= rng.choice([-1, 1])
        add_curve(radius, math.radians(55.0))
        if style == "s_curve":
            segments.append(Segment.straight(float(rng.uniform(10.0, 200.0))))
            used += segments[-1].length_m
            low = np.log(1.2 * min_radius_m)
            radius2 = -np.sign(radius) * float(np.exp(rng.uniform(low, np.log(2500.0))))
            add_curve(radius2, math.radians(55.0))
    if used < total_m:
        segments.append(Segment.straight(total_m - used))
    return tuple(segments)


def _sample_tracks(
    rng: np.random.Generator, fx: float, embedded: bool
) -> tuple[tuple[TrackSpec, ...], list[float]]:
    """Tracks plus the lateral centre offsets (from the main track) of the parallel ones.

    `rng` makes the draws it made before tighter curves, closer tracks and more switches came
    in (the same count, so what is drawn after the tracks keeps its values); the extra switches
    draw from a child generator spawned from it.
    """
    more = rng.spawn(1)[0]
    total = float(np.clip(1.3 * fx, 700.0, 3600.0))
    main_segments = _sample_main_segments(rng, total, 25.0 if embedded else 120.0)
    sleeper = "none" if embedded else str(rng.choice(["concrete", "wood"], p=[0.65, 0.35]))
    base_shine = float(rng.uniform(0.55, 1.0))
    if base_shine < 0.62:  # ~15 %: a little-used siding with dull, rusty rails (same draw)
        base_shine = 0.05 + 3.0 * (base_shine - 0.55)

    def appearance(is_main: bool, gen: np.random.Generator = rng) -> dict:
        shine = base_shine if is_main else float(gen.uniform(0.05, 1.0))
        kind = (
            sleeper
            if (is_main or embedded or gen.random() < 0.7)
            else str(gen.choice(["concrete", "wood"]))
        )
        width = (
            float(gen.uniform(0.24, 0.30)) if kind == "concrete" else float(gen.uniform(0.22, 0.27))
        )
        return {
            "sleeper": kind,
            "sleeper_spacing_m": float(gen.uniform(0.58, 0.68)),
            "sleeper_width_m": width,
            "sleeper_phase_m": float(gen.uniform(0.0, 0.7)),
            "rail_shine": shine,
            "ballast_cover": float(gen.beta(2.0, 3.0)),
        }

    tracks = [
        TrackSpec(
            role="main",
            segments=main_segments,
            start_x_m=float(rng.normal(0.0, 0.05)),
            **appearance(True),
        )
    ]
    num_tracks = int(rng.choice([1, 2, 3, 4], p=[0.35, 0.35, 0.18, 0.12]))
    if embedded:
        num_tracks = int(rng.choice([1, 2], p=[0.4, 0.6]))
    # Lay the extra tracks left and right of the main one. Centre spacings: 3.4 m (old lines,
    # British six-foot) to 4.8 m (modern main lines); tram tracks 2.6 to 3.5 m. Close neighbours
    # reach into the upper part of a crop.
    spacing = (2.6, 3.5) if embedded else (3.4, 4.8)
    left_count = int(rng.integers(0, num_tracks))
    offsets: list[float] = []
    position = 0.0
    for _ in range(left_count):
        position -= float(rng.uniform(*spacing))
        offsets.append(position)
    position = 0.0
    for _ in range(num_tracks - 1 - left_count):
        position += float(rng.uniform(*spacing))
        offsets.append(position)
    for offset in offsets:
        tracks.append(TrackSpec(role="parallel", parent=0, offset_m=offset, **appearance(False)))

    # A switch: a track leaving the main one, either diverging away or crossing to a neighbour.
    # The older draws (ballasted track, 35 %) come from `rng`; the extra ones (another 30 % of
    # ballasted scenes, 40 % of tram scenes, where junctions are tight) from `more`.
    switch: np.random.Generator | None = None
    if not embedded and rng.random() < 0.35:
        switch = rng
    elif more.random() < (0.4 if embedded else 0.3):
        switch = more
    if switch is not None:
        gen = switch
        start_s = BEHIND_CAMERA_M + float(gen.uniform(10.0, min(250.0, 0.12 * fx)))
        if gen is more:  # the extra switches lie near, where crops see them
            start_s = BEHIND_CAMERA_M + float(gen.uniform(3.0, min(80.0, 0.06 * fx)))
        radius = float(gen.uniform(190.0, 600.0)) if not embedded else float(gen.uniform(25, 80))
        neighbours = [o for o in offsets if abs(o) < 5.0]
        if neighbours and gen.random() < 0.5:
            target = float(gen.choice(neighbours))
            sign = np.sign(target)
            alpha = math.acos(1.0 - abs(target) / (2.0 * radius))
            arc = radius * alpha
            segments = (
                Segment.arc(arc, sign * radius),
                Segment.arc(arc, -sign * radius),
                Segment.straight(float(gen.uniform(10.0, 40.0))),
            )
        else:
            free_sides = [s for s in (-1.0, 1.0) if not any(np.sign(o) == s for o in offsets)]
            sign = float(gen.choice(free_sides)) if free_sides else float(gen.choice([-1.0, 1.0]))
            arc = radius * math.atan(1.0 / float(gen.uniform(7.0, 12.0)))
            if embedded:  # a tram junction turns off into a side street
                arc = radius * math.radians(float(gen.uniform(25.0, 55.0)))
            segments = (Segment.arc(arc, sign * radius), Segment.straight(total * 0.6))
        tracks.append(
            TrackSpec(
                role="diverging",
                segments=segments,
                parent=0,
                start_s_m=start_s,
                **appearance(False, gen),
            )
        )
    return tuple(tracks), offsets


SURFACE_COLOURS: dict[str, tuple[Colour, Colour]] = {
    "grass": ((0.07, 0.12, 0.04), (0.36, 0.46, 0.20)),
    "dry_grass": ((0.22, 0.19, 0.10), (0.64, 0.57, 0.38)),
    "soil": ((0.17, 0.13, 0.09), (0.48, 0.40, 0.30)),
    "sand": ((0.40, 0.35, 0.26), (0.80, 0.72, 0.58)),
    "snow": ((0.62, 0.66, 0.72), (0.96, 0.97, 0.99)),
    "asphalt": ((0.12, 0.12, 0.13), (0.42, 0.41, 0.40)),
    "brick": ((0.25, 0.14, 0.10), (0.62, 0.40, 0.30)),
    "cobbles": ((0.16, 0.16, 0.16), (0.55, 0.53, 0.50)),
}
BALLAST_PALETTES: tuple[tuple[Colour, Colour], ...] = (
    ((0.20, 0.20, 0.21), (0.66, 0.65, 0.63)),  # grey granite
    ((0.16, 0.16, 0.17), (0.52, 0.51, 0.50)),  # dark basalt
    ((0.24, 0.19, 0.14), (0.64, 0.56, 0.46)),  # brown
    ((0.32, 0.30, 0.27), (0.78, 0.75, 0.70)),  # dusty light
    ((0.22, 0.18, 0.16), (0.58, 0.50, 0.47)),  # reddish porphyry
)
BALLAST_NAMES = ("granite", "basalt", "brown", "dusty", "porphyry")
# Held out of the training world: pale cream limestone, far lighter and warmer than any of the
# above (as on lines ballasted with local limestone).
HELDOUT_BALLAST_PALETTE: tuple[Colour, Colour] = ((0.42, 0.39, 0.32), (0.94, 0.90, 0.80))
# Track-bed ramps of the embedded surfaces (dark, light).
EMBEDDED_COLOURS: dict[str, tuple[Colour, Colour]] = {
    "asphalt": ((0.10, 0.10, 0.11), (0.36, 0.35, 0.34)),
    "cobbles": ((0.15, 0.15, 0.15), (0.55, 0.52, 0.48)),
    "paving": ((0.24, 0.22, 0.20), (0.62, 0.58, 0.54)),
    "grass": ((0.05, 0.11, 0.03), (0.33, 0.47, 0.17)),
    "concrete": ((0.30, 0.30, 0.29), (0.70, 0.69, 0.66)),
}
# The embedded surfaces the training world draws, and how often (HELDOUT_EMBEDDED is not here).
TRAIN_EMBEDDED: dict[str, float] = {"asphalt": 0.32, "cobbles": 0.22, "paving": 0.24, "grass": 0.22}


def _sample_ground(
    rng: np.random.Generator,
    embedded: str,
    extra: np.random.Generator | None = None,
    style: str = "train",
) -> GroundSpec:
    """Ground of one scene; `rng` draws what older versions drew (same values), `extra` the rest."""
    if embedded:
        surface = str(rng.choice(["asphalt", "cobbles", "brick"], p=[0.5, 0.3, 0.2]))
    else:
        surface = str(
            rng.choice(
                ["grass", "dry_grass", "soil", "sand", "snow", "asphalt", "brick"],
                p=[0.34, 0.2, 0.12, 0.07, 0.09, 0.12, 0.06],
            )
        )
    dark, light = SURFACE_COLOURS[surface]
    palette = int(rng.integers(len(BALLAST_PALETTES)))
    b_dark, b_light = BALLAST_PALETTES[palette]
    kind = BALLAST_NAMES[palette]
    if style == "heldout":
        b_dark, b_light = HELDOUT_BALLAST_PALETTE
        kind = HELDOUT_BALLAST
    snow = float(rng.uniform(0.2, 0.9)) if surface == "snow" else 0.0
    ground = GroundSpec(
        surface=surface,
        surface_dark=_colour(rng, dark, 0.03),
        surface_light=_colour(rng, light, 0.05),
        ballast_dark=_colour(rng, b_dark, 0.02),
        ballast_light=_colour(rng, b_light, 0.04),
        ballast_stone_m=float(rng.uniform(0.035, 0.06)),
        ballast_shoulder_m=float(rng.uniform(1.8, 2.6)),
        dirt_between=float(rng.beta(1.5, 2.5)),
        embedded=embedded,
        snow_cover=snow,
        wetness=float(rng.uniform(0.3, 1.0)) if rng.random() < 0.15 else 0.0,
        texture_angle_deg=float(rng.uniform(0.0, 360.0)),
        ballast_kind=kind,
    )
    if extra is None:
        return ground
    changes: dict[str, object] = {}
    if embedded:
        e_dark, e_light = EMBEDDED_COLOURS[embedded]
        if embedded == "paving" and extra.random() < 0.3:  # red concrete blocks
            e_dark, e_light = (0.28, 0.14, 0.11), (0.62, 0.36, 0.28)
        changes |= {
            "embed_dark": _colour(extra, e_dark, 0.02),
            "embed_light": _colour(extra, e_light, 0.04),
            "embed_half_m": float(extra.uniform(1.05, 1.75)),
        }
        if embedded == "grass" and extra.random() < 0.5:  # lawn track through a park
            changes |= {
                "surface": "grass",
                "surface_dark": _colour(extra, SURFACE_COLOURS["grass"][0], 0.03),
                "surface_light": _colour(extra, SURFACE_COLOURS["grass"][1], 0.05),
            }
    # Old snow lying in patches on a line whose surroundings are not snowfields (late winter).
    if surface != "snow" and extra.random() < 0.07:
        changes["snow_cover"] = float(extra.uniform(0.15, 0.6))
    # Autumn leaf litter and weeds through the ballast of little-maintained lines.
    if surface != "snow" and extra.random() < 0.12:
        changes["leaves"] = float(extra.uniform(0.15, 0.8))
    if not embedded and extra.random() < 0.15:
        changes["overgrowth"] = float(extra.uniform(0.2, 0.9))
    return dataclasses.replace(ground, **changes) if changes else ground


# Sunny scenes with the shade of things outside the frame over the track (`offframe_shade`).
# 0.4 until the twenty-fourth session: the world's track contrast (`iqr`) reached the real 95 %
# quantile on some fresh sets only.
OFFFRAME_SHADE_PROBABILITY = 0.6


def offframe_shade(extra: np.random.Generator, lighting: LightingSpec) -> LightingSpec:
    """Sometimes lay the shade of trees, buildings and bridges outside the frame over the ground.

    Real sunny footage is full of it (a line through woods, a cutting, a town), and the world had
    shadows only of what it draws. Crops part in sun and part in shade carry the track contrast
    that real crops reach and the world's did not (the ``iqr`` statistic, `core.world.stats`),
    and shade on clean track is a classic false alarm. Drawn last from `extra` (after every
    older draw), so every other scene keeps its values; depth 0.5-1 of the direct sun.

    Args:
        extra: the scene's generator for later content.
        lighting: a sunny daylight scene's lighting.
    """
    if extra.random() >= OFFFRAME_SHADE_PROBABILITY:
        return lighting
    return dataclasses.replace(lighting, offframe_shade=float(extra.uniform(0.5, 1.0)))


def _sample_markings(
    rng: np.random.Generator, ground: GroundSpec, offsets: list[float]
) -> RoadMarkings:
    """Lane lines (and, on a tram street, zebra crossings) where there is asphalt road."""
    street = bool(ground.embedded) and "asphalt" in (ground.embedded, ground.surface)
    roadside = not ground.embedded and ground.surface == "asphalt"
    if not (street or roadside) or rng.random() > (0.65 if street else 0.4):
        return RoadMarkings()
    reach = ground.embed_half_m if ground.embedded else ground.ballast_shoulder_m + 1.0
    left_edge = min([0.0, *offsets]) - reach
    right_edge = max([0.0, *offsets]) + reach
    lanes: list[float] = []
    for side, edge in ((1.0, right_edge), (-1.0, left_edge)):
        if rng.random() < 0.75:
            first = edge + side * float(rng.uniform(0.1, 1.5))
            lanes.append(first)
            if rng.random() < 0.5:  # the next lane's line
                lanes.append(first + side * float(rng.uniform(2.8, 3.6)))
    solid = rng.random() < 0.45
    zebras: list[float] = []
    if street and rng.random() < 0.5:
        s = BEHIND_CAMERA_M + float(rng.uniform(6.0, 60.0))
        for _ in range(int(rng.integers(1, 3))):
            zebras.append(s)
            s += float(rng.uniform(40.0, 150.0))
    yellow = rng.random() < 0.2
    return RoadMarkings(
        lane_offsets_m=tuple(lanes),
        lane_width_m=float(rng.uniform(0.1, 0.16)),
        dash_m=0.0 if solid else float(rng.uniform(2.0, 4.0)),
        gap_m=0.0 if solid else float(rng.uniform(2.5, 9.0)),
        zebra_s_m=tuple(zebras),
        zebra_length_m=float(rng.uniform(3.0, 5.0)),
        zebra_half_m=max(-left_edge, right_edge) + float(rng.uniform(2.0, 7.0)),
        zebra_stripe_m=float(rng.uniform(0.4, 0.6)),
        colour=_colour(rng, (0.85, 0.72, 0.18) if yellow else (0.88, 0.88, 0.85), 0.02),
    )


def _sample_sky_light_weather(
    rng: np.random.Generator,
) -> tuple[SkySpec, LightingSpec, WeatherSpec]:
    # Mostly daylight, as in real driving footage (RailSem19 has few night frames).
    time_of_day = str(rng.choice(TIMES_OF_DAY, p=[0.6, 0.24, 0.1, 0.06]))
    sun_azimuth = float(rng.uniform(-180.0, 180.0))
    if time_of_day == "day":
        sky = SkySpec(
            zenith=_colour(rng, (0.28, 0.45, 0.78), 0.05),
            horizon=_colour(rng, (0.72, 0.80, 0.88), 0.04),
            cloud_cover=float(rng.uniform(0.0, 0.8)),
            sun_elevation_deg=float(rng.uniform(15.0, 60.0)),
        )
        light = LightingSpec(
            "day", ambient=float(rng.uniform(0.45, 0.6)), sun=float(rng.uniform(0.5, 0.8))
        )
        fog = float(np.exp(rng.uniform(np.log(1.5e-4), np.log(8e-4))))
        fog_colour = sky.horizon
    elif time_of_day == "overcast":
        grey = float(rng.uniform(0.6, 0.85))
        sky = SkySpec(
            zenith=_colour(rng, (grey - 0.12, grey - 0.1, grey - 0.06), 0.02),
            horizon=_colour(rng, (grey, grey, grey + 0.02), 0.02),
            cloud_cover=1.0,
            cloud_colour=_colour(rng, (grey - 0.1,) * 3, 0.02),
            sun_elevation_deg=float(rng.uniform(20.0, 50.0)),
        )
        light = LightingSpec("overcast", ambient=float(rng.uniform(0.8, 1.0)), sun=0.0)
        fog = float(np.exp(rng.uniform(np.log(3e-4), np.log(2e-3))))
        fog_colour = sky.horizon
    elif time_of_day == "dusk":
        sky = SkySpec(
            zenith=_colour(rng, (0.18, 0.22, 0.42), 0.04),
            horizon=_colour(rng, (0.85, 0.55, 0.35), 0.06),
            cloud_cover=float(rng.uniform(0.0, 0.7)),
            cloud_colour=_colour(rng, (0.75, 0.5, 0.45), 0.05),
            hill_colour=(0.25, 0.22, 0.28),
            sun_elevation_deg=float(rng.uniform(-2.0, 8.0)),
        )
        light = LightingSpec(
            "dusk",
            ambient=float(rng.uniform(0.35, 0.55)),
            sun=float(rng.uniform(0.15, 0.4)),
            sun_colour=(1.0, 0.7, 0.45),
            headlights=bool(rng.random() < 0.5),
            headlight_strength=float(rng.uniform(0.3, 0.8)),
        )
        fog = float(np.exp(rng.uniform(np.log(2e-4), np.log(1.5e-3))))
        fog_colour = _colour(rng, (0.55, 0.45, 0.42), 0.03)
    else:
        sky = SkySpec(
            zenith=_colour(rng, (0.02, 0.03, 0.06), 0.01),
            horizon=_colour(rng, (0.10, 0.09, 0.10), 0.02),
            cloud_cover=float(rng.uniform(0.0, 0.6)),
            cloud_colour=(0.08, 0.08, 0.09),
            hill_colour=(0.04, 0.04, 0.05),
            treeline_colour=(0.02, 0.02, 0.02),
            sun_elevation_deg=-20.0,
        )
        light = LightingSpec(
            "night",
            ambient=float(rng.uniform(0.04, 0.1)),
            sun=0.0,
            headlights=True,
            headlight_strength=float(rng.uniform(0.8, 1.6)),
        )
        fog = float(np.exp(rng.uniform(np.log(2e-4), np.log(1e-3))))
        fog_colour = (0.05, 0.05, 0.06)
    if rng.random() < 0.15:  # real fog
        fog = float(np.exp(rng.uniform(np.log(2e-3), np.log(1.5e-2))))
        fog_colour = (
            _colour(rng, (0.72, 0.74, 0.76), 0.03) if time_of_day != "night" else fog_colour
        )
    sky = dataclasses.replace(
        sky,
        sun_azimuth_deg=sun_azimuth,
        hill_height_deg=float(rng.choice([0.0, rng.uniform(0.2, 1.0), rng.uniform(1.0, 4.0)])),
        treeline_height_deg=float(rng.choice([0.0, rng.uniform(0.1, 0.8)])),
    )
    rain = float(rng.uniform(0.2, 1.0)) if rng.random() < 0.1 else 0.0
    weather = WeatherSpec(
        fog_density=fog,
        fog_colour=fog_colour,
        rain=rain,
        rain_angle_deg=float(rng.normal(0.0, 10.0)),
        rain_seed=int(rng.integers(0, 2**31)),
    )
    return sky, light, weather


def _defocus_tail(t: float) -> float:
    """Map a uniform draw t in [0, 1] to a defocus sigma of 0.5..8 px (1920 px frame), long-tailed.

    Most dashcam frames are slightly soft (t < 0.8: 0.5..1.9 px, the old range); a few (dirty or
    wet windscreen, focus hunting, a soft lens) are very blurry: 10 % above 2.6 px, 3 % above
    4.5 px. Real footage goes that soft: its crops span 2.3 decades of Laplacian variance
    (`core.world.stats`), the old world's 1.7.
    """
    return 0.5 + 1.1 * t + 0.9 * t**3 + 5.5 * t**24


# White-balance casts of real cameras: (angle range in degrees, strength range, probability).
# The angle is the cast's direction in the plane of log(B/R) (0 deg: cold blue) and green vs
# magenta (90 deg: green); the strength is the log-gain length. Real footage shows cold blue
# (shade and snow under a clear sky, LED and mercury light), cyan and green (fluorescent light,
# cheap video sensors, auto white balance fooled by vegetation) and warm amber (sodium lamps,
# low sun, tungsten). The world's materials lean warm, so the cold casts reach furthest.
WHITE_BALANCE_CASTS: dict[str, tuple[tuple[float, float], tuple[float, float], float]] = {
    "blue": ((-15.0, 15.0), (0.15, 0.8), 0.3),
    "cyan": ((30.0, 60.0), (0.1, 0.5), 0.2),
    "green": ((75.0, 105.0), (0.1, 0.5), 0.15),
    "amber": ((165.0, 195.0), (0.1, 0.75), 0.35),
}
CAST_PROBABILITY = 0.45  # frames with a clear cast; the others keep the small, old jitter


def _cast_gains(rng: np.random.Generator, cast: str = "") -> np.ndarray:
    """Per-channel gains (3,) of one clear white-balance cast (WHITE_BALANCE_CASTS), luma ~1.

    Args:
        rng: draws the cast's direction and strength (and which cast, when `cast` is "").
        cast: a WHITE_BALANCE_CASTS name, or "" to draw one with the table's probabilities.
    """
    names = list(WHITE_BALANCE_CASTS)
    if not cast:
        p = [WHITE_BALANCE_CASTS[n][2] for n in names]
        cast = names[int(rng.choice(len(names), p=p))]
    (a0, a1), (s0, s1), _ = WHITE_BALANCE_CASTS[cast]
    angle = math.radians(float(rng.uniform(a0, a1)))
    strength = float(rng.uniform(s0, s1))
    temperature, tint = strength * math.cos(angle), strength * math.sin(angle)
    gains = np.exp(
        [-temperature / 2 - tint / 3, 2 * tint / 3, temperature / 2 - tint / 3]
    )  # R, G, B
    # Exposure decides brightness; a cast only moves colour.
    return gains / float(gains @ np.array([0.299, 0.587, 0.114]))


# Training frames whose white balance is pulled toward blue on top of everything else: sky-lit
# shade, overcast light and snow. Real crops are cooler than the world's, whose materials lean
# warm: median B / (R + G + B) 0.328 against about 0.31, and the world's 95 % quantile reached the
# real one by a hair or not at all (`chrom_b`, `core.world.stats`).
COOL_LIGHT_PROBABILITY = 0.2
WARM_CAST = 0.15  # log(B / R) below -WARM_CAST: a frame that already has a warm cast


def cooler_light(extra: np.random.Generator, sensor: SensorSpec) -> SensorSpec:
    """Sometimes add a blue cast (WHITE_BALANCE_CASTS["blue"]) to a training frame's gains.

    In COOL_LIGHT_PROBABILITY of the frames, unless the frame has a clear warm cast already.
    Drawn last from `extra`, the scene's generator for later content, so every other scene and
    every earlier draw keep their values; gains stay within the sensor's [0.6, 1.6].

    Args:
        extra: the scene's generator for later content.
        sensor: the frame's sensor as `_sample_sensor` drew it.
    """
    red, _, blue = sensor.colour_gain
    # A frame with a clear warm cast (sodium light, low sun) keeps it: the world's red tail is
    # as near the real one as its blue tail was.
    if extra.random() >= COOL_LIGHT_PROBABILITY or math.log(blue / red) < -WARM_CAST:
        return sensor
    gains = np.clip(np.asarray(sensor.colour_gain) * _cast_gains(extra, "blue"), 0.6, 1.6)
    return dataclasses.replace(sensor, colour_gain=tuple(float(g) for g in gains))


def _sample_sensor(rng: np.random.Generator, width: int) -> SensorSpec:
    """Camera response and degradations of one frame, drawn the way real cameras differ.

    `rng` makes exactly the draws it made before the wider distributions came in (the same
    count, so everything drawn after the sensor keeps its values); the newer choices come from
    a child generator spawned from it, which does not advance it.
    """
    scale = width / 1920.0
    more = rng.spawn(1)[0]
    jitter = rng.normal(0.0, 0.05, 3)
    # The everyday white-balance error lies on the blue-amber (colour temperature) axis; its
    # green-magenta part is kept small (it turned grey ballast pink or violet).
    temperature = 0.9 * (jitter[0] - jitter[2])
    tint = jitter[1] - 0.5 * (jitter[0] + jitter[2])
    level = float(jitter.mean())
    gains = 1.0 + level + np.array([temperature, 0.3 * tint, -temperature])
    if more.random() < CAST_PROBABILITY:
        gains = gains * _cast_gains(more)
    gains = np.clip(gains, 0.6, 1.6)
    # Auto exposure misjudges backlight, snow, tunnels and dark ballast by up to a stop or so.
    exposure = float(np.exp(rng.normal(0.0, 0.3)))
    gamma = float(rng.uniform(0.8, 1.2))
    saturation = float(rng.uniform(0.5, 1.3))
    vignette = float(rng.uniform(0.0, 0.45))
    defocus = _defocus_tail(float(rng.uniform(0.0, 1.0))) * scale
    zoom = float(rng.uniform(0.0, 0.012)) if rng.random() < 0.3 else 0.0
    if more.random() < 0.15:
        # Long exposure at speed (dusk, tunnels, cheap cameras): the near track streaks.
        zoom = float(more.uniform(0.012, 0.05))
    motion = float(rng.uniform(0.0, 5.0)) * scale if rng.random() < 0.12 else 0.0
    if more.random() < 0.15:
        motion = float(more.uniform(2.0, 14.0)) * scale  # camera shake on rough track
    motion_angle = float(rng.uniform(0.0, 180.0))
    noise_sigma = float(rng.uniform(0.5, 4.0))
    shot_noise = float(rng.uniform(0.0, 1.5))
    jpeg_quality = int(rng.integers(55, 96)) if rng.random() < 0.7 else 0
    # Picture styles, log-uniform from flat video profiles (0.75) to punchy stills (3.2): the
    # curve pivots near the track's own level and keeps the shadows, so only a steep one adds
    # the contrast real track shows in sun, snow and on concrete sleepers.
    contrast = float(np.exp(more.uniform(math.log(0.75), math.log(3.2))))
    sharpen = float(more.uniform(0.3, 1.5)) if more.random() < 0.5 else 0.0
    if more.random() < 0.35:
        # A video still: the codec and denoiser remove the noise and fine texture, and the
        # camera records fewer pixels than the frame has (softer, blockier, quieter).
        jpeg_quality = int(more.integers(20, 60))
        noise_sigma *= 0.35
        shot_noise *= 0.35
        defocus = max(defocus, float(more.uniform(1.0, 3.5)) * scale)
    return SensorSpec(
        exposure=exposure,
        gamma=gamma,
        colour_gain=tuple(float(g) for g in gains),
        saturation=saturation,
        vignette=vignette,
        defocus_px=defocus,
        motion_zoom=zoom,
        motion_px=motion,
        motion_angle_deg=motion_angle,
        noise_sigma=noise_sigma,
        shot_noise=shot_noise,
        jpeg_quality=jpeg_quality,
        contrast=contrast,
        sharpen=sharpen,
    )


def _sample_objects(
    rng: np.random.Generator,
    offsets: list[float],
    ground: GroundSpec,
    fx: float,
    n_tracks: int,
) -> tuple[tuple[SceneObject, ...], Catenary]:
    left_edge = min([0.0, *offsets]) - 1.0
    right_edge = max([0.0, *offsets]) + 1.0
    view_m = float(np.clip(0.25 * fx, 150.0, 900.0))  # how far along the track objects matter
    urban = ground.surface in ("asphalt", "brick", "cobbles") or bool(ground.embedded)
    objects: list[SceneObject] = []
    catenary = Catenary()

    if rng.random() < (0.6 if not ground.embedded else 0.8):
        spacing = (
            float(rng.uniform(45.0, 65.0))
            if not ground.embedded
            else float(rng.uniform(25.0, 40.0))
        )
        side = float(rng.choice([-1.0, 1.0]))
        both = n_tracks >= 2 and rng.random() < 0.5
        colour = _colour(
            rng,
            [(0.35, 0.36, 0.37), (0.55, 0.54, 0.52), (0.40, 0.30, 0.22)][int(rng.integers(3))],
            0.03,
        )
        mast_height = float(rng.uniform(7.0, 8.5))
        mast_width = float(rng.uniform(0.22, 0.45))
        lateral_gap = float(rng.uniform(2.4, 3.4))
        s = BEHIND_CAMERA_M + float(rng.uniform(4.0, spacing))
        while s < view_m * 2.5:
            sides = (-1.0, 1.0) if both else (side,)
            for sd in sides:
                lateral = (right_edge + lateral_gap) if sd > 0 else (left_edge - lateral_gap)
                objects.append(
                    Mast(
                        s,
                        lateral,
                        mast_height,
                        mast_width,
                        colour,
                        arm_to_m=0.0 if both else sd * -1.0,
                    )
                )
            s += spacing * float(rng.uniform(0.95, 1.05))
        over = tuple(range(n_tracks))
        catenary = Catenary(
            over_tracks=over,
            contact_height_m=float(rng.uniform(5.1, 5.8)),
            messenger_height_m=float(rng.uniform(6.4, 7.2)),
        )
    if rng.random() < 0.2:
        side = float(rng.choice([-1.0, 1.0]))
        lateral = (right_edge if side > 0 else left_edge) + side * float(rng.uniform(5.0, 12.0))
        spacing = float(rng.uniform(35.0, 55.0))
        s = BEHIND_CAMERA_M + 4.0 + float(rng.uniform(0.0, spacing))
        while s < view_m * 2.0:
            objects.append(
                Pole(s, lateral, float(rng.uniform(7.0, 9.5)), float(rng.uniform(0.2, 0.3)))
            )
            s += spacing
    if rng.random() < (0.18 if not urban else 0.35):
        sides = [float(rng.choice([-1.0, 1.0]))] if rng.random() < 0.75 else [-1.0, 1.0]
        start = BEHIND_CAMERA_M + float(rng.uniform(0.0, 0.4 * view_m))
        length = float(rng.uniform(60.0, 300.0))
        for side in sides:
            edge = (right_edge if side > 0 else left_edge) + side * float(rng.uniform(0.6, 0.75))
            objects.append(
                Platform(
                    start,
                    start + length,
                    edge,
                    height_m=float(rng.uniform(0.55, 0.96)),
                    width_m=float(rng.uniform(3.0, 9.0)),
                    colour=_colour(rng, (0.55, 0.54, 0.52), 0.06),
                    face_colour=_colour(rng, (0.42, 0.41, 0.40), 0.05),
                    line_colour=[(0.95, 0.88, 0.25), (0.92, 0.92, 0.9)][int(rng.integers(2))],
                    line_offset_m=float(rng.uniform(0.4, 0.9)),
                )
            )
    if rng.random() < 0.13:
        objects.append(
            Bridge(
                BEHIND_CAMERA_M + float(rng.uniform(30.0, 0.8 * view_m)),
                clearance_m=float(rng.uniform(5.8, 8.0)),
                thickness_m=float(rng.uniform(0.9, 2.2)),
                half_span_m=float(rng.uniform(15.0, 60.0)),
                pier_lateral_m=max(abs(left_edge), right_edge) + float(rng.uniform(2.0, 5.0)),
                colour=_colour(rng, (0.52, 0.51, 0.49), 0.06),
            )
        )
    elif rng.random() < 0.07:
        half = max(abs(left_edge), right_edge) + float(rng.uniform(1.5, 2.5))
        objects.append(
            Tunnel(
                BEHIND_CAMERA_M + float(rng.uniform(60.0, max(80.0, 0.6 * view_m))),
                half_width_m=half,
                height_m=float(rng.uniform(6.5, 8.5)),
                centre_lateral_m=(left_edge + right_edge) / 2.0,
                colour=_colour(rng, (0.45, 0.43, 0.40), 0.06),
            )
        )
    for side in (-1.0, 1.0):
        if rng.random() < (0.55 if not urban else 0.2):
            edge = right_edge if side > 0 else left_edge
            objects.append(
                TreeLine(
                    edge + side * float(rng.uniform(7.0, 35.0)),
                    BEHIND_CAMERA_M + float(rng.uniform(-5.0, 0.3 * view_m)),
                    BEHIND_CAMERA_M + float(rng.uniform(0.5, 4.0)) * view_m,
                    height_m=float(rng.uniform(6.0, 22.0)),
                    colour=_colour(rng, (0.12, 0.19, 0.09), 0.03),
                    seed=int(rng.integers(0, 2**31)),
                )
            )
    if rng.random() < 0.55 and ground.surface not in ("asphalt", "brick"):
        for _ in range(int(rng.integers(3, 30))):
            side = float(rng.choice([-1.0, 1.0]))
            edge = right_edge if side > 0 else left_edge
            objects.append(
                Bush(
                    BEHIND_CAMERA_M + float(rng.uniform(5.0, 1.2 * view_m)),
                    edge + side * float(rng.uniform(2.5, 14.0)),
                    width_m=float(rng.uniform(0.6, 4.0)),
                    height_m=float(rng.uniform(0.4, 2.5)),
                    colour=_colour(rng, (0.15, 0.22, 0.09), 0.04),
                    seed=int(rng.integers(0, 2**31)),
                )
            )
    if rng.random() < (0.25 if not urban else 0.4):
        side = float(rng.choice([-1.0, 1.0]))
        edge = right_edge if side > 0 else left_edge
        style = str(rng.choice(["posts", "wall"], p=[0.6, 0.4]))
        objects.append(
            Fence(
                edge + side * float(rng.uniform(2.5, 7.0)),
                BEHIND_CAMERA_M + float(rng.uniform(0.0, 100.0)),
                BEHIND_CAMERA_M + float(rng.uniform(150.0, 2.0 * view_m)),
                height_m=float(rng.uniform(1.2, 2.2))
                if style == "posts"
                else float(rng.uniform(2.0, 4.0)),
                style=style,
                colour=_colour(rng, (0.40, 0.40, 0.38), 0.06),
            )
        )
    if (urban and rng.random() < 0.7) or rng.random() < 0.05:
        for _ in range(int(rng.integers(1, 7))):
            side = float(rng.choice([-1.0, 1.0]))
            edge = right_edge if side > 0 else left_edge
            palette = [
                (0.55, 0.45, 0.38),
                (0.62, 0.60, 0.56),
                (0.45, 0.30, 0.24),
                (0.70, 0.66, 0.58),
            ]
            objects.append(
                Building(
                    BEHIND_CAMERA_M + float(rng.uniform(10.0, 1.5 * view_m)),
                    edge + side * float(rng.uniform(8.0, 40.0)),
                    length_m=float(rng.uniform(8.0, 50.0)),
                    depth_m=float(rng.uniform(6.0, 20.0)),
                    height_m=float(rng.uniform(4.0, 25.0)),
                    colour=_colour(rng, palette[int(rng.integers(len(palette)))], 0.05),
                )
            )
    return tuple(objects), catenary


def _drizzle_mist(
    rng: np.random.Generator,
    sky: SkySpec,
    lighting: LightingSpec,
    weather: WeatherSpec,
    ground: GroundSpec,
) -> tuple[SkySpec, LightingSpec, WeatherSpec, GroundSpec]:
    """The held-out weather: fine drizzle, a ground mist, soaked ground and hardly any sun."""
    if lighting.time_of_day == "night":
        colour = (0.06, 0.06, 0.07)
    elif lighting.time_of_day == "dusk":
        colour = _colour(rng, (0.50, 0.46, 0.46), 0.03)
    else:
        colour = _colour(rng, (0.77, 0.79, 0.81), 0.03)
    weather = dataclasses.replace(
        weather,
        condition=HELDOUT_WEATHER,
        mist=float(np.exp(rng.uniform(np.log(0.008), np.log(0.04)))),
        mist_height_m=float(rng.uniform(2.0, 6.0)),
        mist_colour=colour,
        rain=float(rng.uniform(0.08, 0.25)),
        rain_angle_deg=float(rng.normal(0.0, 4.0)),
        rain_seed=int(rng.integers(0, 2**31)),
    )
    sky = dataclasses.replace(sky, cloud_cover=max(sky.cloud_cover, 0.85))
    lighting = dataclasses.replace(lighting, sun=0.3 * lighting.sun)
    ground = dataclasses.replace(ground, wetness=float(rng.uniform(0.6, 1.0)))
    return sky, lighting, weather, ground


def sample_scene(
    seed: int,
    *,
    width: int = 1920,
    height: int = 1080,
    with_track: bool = True,
    style: str = "train",
) -> SceneSpec:
    """Draw one scene; the same arguments always give an equal spec.

    World styles: "train" (the default, the world the detectors learn from) never draws the
    held-out options; "heldout" draws all of them wherever they apply: every ballast bed has the
    HELDOUT_BALLAST palette, every scene the HELDOUT_WEATHER, and 30 % of the scenes are tram
    track embedded in HELDOUT_EMBEDDED (concrete slabs). A held-out scene keeps the camera and
    most of the layout of the training scene with the same seed.

    Args:
        seed: any non-negative integer.
        width: frame width in px (focal lengths scale with width / 1920).
        height: frame height in px.
        with_track: False gives a scene with no track at all (all-zero rail mask), for negatives.
        style: one of WORLD_STYLES.

    Returns:
        The frozen SceneSpec (its `style` records the style).
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if width < 16 or height < 16:
        raise ValueError(f"frame must be at least 16x16 px, got {width}x{height}")
    if style not in WORLD_STYLES:
        raise ValueError(f"style must be one of {WORLD_STYLES}, got {style!r}")
    rng = np.random.default_rng(seed)
    # World content added later is drawn from its own generator, so the draws of `rng` (and the
    # scenes they made) keep their values.
    extra = np.random.default_rng([seed, 0x5CE7E])
    embedded = str(rng.choice(["asphalt", "cobbles"])) if rng.random() < 0.1 else ""
    if style == "heldout":
        embedded = HELDOUT_EMBEDDED if extra.random() < 0.3 else ""
    elif embedded or extra.random() < 0.05:
        names = list(TRAIN_EMBEDDED)
        embedded = str(extra.choice(names, p=list(TRAIN_EMBEDDED.values())))
    camera = _sample_camera(rng, width, height, bool(embedded))
    tracks, offsets = _sample_tracks(rng, camera.fx * 1920.0 / width, bool(embedded))
    ground = _sample_ground(rng, embedded, extra, style)
    ground = dataclasses.replace(ground, markings=_sample_markings(extra, ground, offsets))
    sky, lighting, weather = _sample_sky_light_weather(rng)
    if style == "heldout":
        sky, lighting, weather, ground = _drizzle_mist(extra, sky, lighting, weather, ground)
    elif weather.rain > 0:  # rain falls on wet ground
        ground = dataclasses.replace(
            ground, wetness=max(ground.wetness, float(extra.uniform(0.5, 1.0)))
        )
    if style == "train" and lighting.time_of_day == "day" and lighting.sun > 0:
        lighting = offframe_shade(extra, lighting)
    sensor = _sample_sensor(rng, width)
    if style == "train":
        sensor = cooler_light(extra, sensor)
    objects, catenary = _sample_objects(
        rng, offsets, ground, camera.fx * 1920.0 / width, len(offsets) + 1
    )
    if not with_track:
        # Keep the surroundings but remove every track-bound thing (ballast, platforms, wires).
        tracks = ()
        objects = tuple(o for o in objects if not isinstance(o, Platform | Mast))
        catenary = Catenary()
    return SceneSpec(
        seed=seed,
        width=width,
        height=height,
        camera=camera,
        tracks=tracks,
        ground=ground,
        sky=sky,
        lighting=lighting,
        weather=weather,
        sensor=sensor,
        objects=objects,
        catenary=catenary,
        texture_seed=int(rng.integers(0, 2**31)),
        style=style,
    )
