"""The Reproject page's widgets: camera, track map and pose, live mounting sliders, hand-over.

The camera's fields live in session state under ``state.REPROJECT_CAMERA_PREFIX + field``: a
preset or an imported calibration writes them all (in the widget's callback, before the number
inputs and sliders are drawn), the inputs then edit them one by one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from pathlib import Path

import streamlit as st

from core.geometry.calibration import PRESETS, camera_to_toml
from core.geometry.camera import Camera
from core.geometry.trackmap import GeoPose, Pose, TrackMap
from ui import cache, common, state
from ui.cache import Picture, ReprojectionView

CALIBRATION_TYPES = ["toml", "json", "yaml", "yml", "xml"]
TRACK_TYPES = ["csv", "geojson", "json"]

# Number inputs: field -> (label, step, format).
_INTRINSICS = {
    "width": ("Width (px)", 1, "%d"),
    "height": ("Height (px)", 1, "%d"),
    "fx": ("fx (px)", 10.0, "%.2f"),
    "fy": ("fy (px)", 10.0, "%.2f"),
    "cx": ("cx (px)", 1.0, "%.2f"),
    "cy": ("cy (px)", 1.0, "%.2f"),
    "k1": ("k1", 0.01, "%.4f"),
    "k2": ("k2", 0.01, "%.4f"),
}
# Sliders: field -> (label, min, max, step, help).
_MOUNTING = {
    "pitch_deg": ("Pitch (deg)", -20.0, 40.0, 0.05, "Positive looks down."),
    "yaw_deg": ("Yaw (deg)", -20.0, 20.0, 0.05, "Positive looks right."),
    "roll_deg": ("Roll (deg)", -20.0, 20.0, 0.05, "Rotation about the optical axis."),
    "height_m": ("Height (m)", 0.5, 8.0, 0.01, "Camera centre above the rail top."),
}
_TRACK_SOURCES = {
    "straight": "Straight track",
    "curve": "Curve of radius R",
    "upload": "Upload a track map (CSV or GeoJSON)",
}


@dataclass(frozen=True, slots=True)
class TrackChoice:
    """The track map, where the train stands on it, and the track's cross-section."""

    track_map: TrackMap
    pose: Pose | GeoPose
    gauge_m: float
    rail_head_m: float


def _key(field: str) -> str:
    return f"{state.REPROJECT_CAMERA_PREFIX}{field}"


def _load_camera(camera: Camera) -> None:
    """Write every field of `camera` into the inputs' session keys (call before they are drawn)."""
    cx, cy = camera.principal_point
    values = {field: getattr(camera, field) for field in _INTRINSICS} | {"cx": cx, "cy": cy}
    for field, value in values.items():
        st.session_state[_key(field)] = int(value) if field in ("width", "height") else float(value)
    for field, (_, low, high, _, _) in _MOUNTING.items():
        st.session_state[_key(field)] = float(min(max(getattr(camera, field), low), high))


def _apply_preset() -> None:
    _load_camera(PRESETS[st.session_state[state.REPROJECT_PRESET]])
    state.set_reproject_notice(None)


def _apply_calibration() -> None:
    from core.io.images import ImageError

    uploaded = st.session_state.get(state.REPROJECT_CALIBRATION)
    if uploaded is None:
        return
    try:
        camera = cache.calibration(uploaded.getvalue(), uploaded.name)
    except (ValueError, ImageError, OSError) as err:
        state.set_reproject_notice(f"Could not use the calibration: {err}")
        return
    _load_camera(camera)
    state.set_reproject_notice(None)


def camera_input() -> Camera:
    """Preset, calibration import and intrinsics; the mounting comes from `live_view`'s sliders.

    Returns:
        The camera as the inputs give it (stops the page, with a message, on invalid values).
    """
    if any(_key(field) not in st.session_state for field in (*_INTRINSICS, *_MOUNTING)):
        _load_camera(PRESETS[st.session_state.get(state.REPROJECT_PRESET, next(iter(PRESETS)))])
    preset_col, upload_col = st.columns([1, 2])
    preset_col.selectbox(
        "Camera preset",
        list(PRESETS),
        key=state.REPROJECT_PRESET,
        on_change=_apply_preset,
        help="Fills in every field below; edit them or nudge the mounting afterwards.",
    )
    upload_col.file_uploader(
        "Or import a calibration: OpenCV YAML / XML / JSON (cv2.FileStorage: camera_matrix, "
        "distortion_coefficients, image_width, image_height), plain JSON, or TOML",
        type=CALIBRATION_TYPES,
        key=state.REPROJECT_CALIBRATION,
        on_change=_apply_calibration,
    )
    notice = state.take_reproject_notice()
    if notice:
        st.error(notice)
    values = {}
    for column, (field, (label, step, fmt)) in zip(
        st.columns(4) + st.columns(4), _INTRINSICS.items(), strict=True
    ):
        values[field] = column.number_input(label, step=step, format=fmt, key=_key(field))
    values |= {field: st.session_state[_key(field)] for field in _MOUNTING}
    with common.user_errors("Invalid camera"):
        return Camera(**values)


def track_input() -> TrackChoice | None:
    """The track map (generated or uploaded), the pose on it, gauge and rail head width.

    Returns:
        The choice, or None (no map uploaded yet, or a bad one: reported already).
    """
    source = st.radio(
        "Track map",
        list(_TRACK_SOURCES),
        format_func=_TRACK_SOURCES.get,
        horizontal=True,
        key=state.REPROJECT_TRACK_SOURCE,
    )
    if source == "upload":
        uploaded = st.file_uploader(
            "CSV with columns x_m,y_m (metres; optional column 'line' to hold several tracks) "
            "or GeoJSON LineStrings in [lon, lat]",
            type=TRACK_TYPES,
            key=state.REPROJECT_TRACK_UPLOAD,
        )
        if uploaded is None:
            st.info("Upload a track map, or pick a generated track.")
            return None
        with common.user_errors("Could not read the track map"):
            track_map = cache.track_map(uploaded.getvalue(), uploaded.name)
        pose = pose_input(track_map, uploaded.file_id)
    else:
        with common.user_errors("Could not generate the track"):
            if source == "curve":
                radius = st.number_input(
                    "R: radius (m), negative turns left",
                    min_value=-20000.0,
                    max_value=20000.0,
                    value=300.0,
                    step=10.0,
                    key=state.REPROJECT_RADIUS,
                )
                track_map = TrackMap.curve(radius)
            else:
                track_map = TrackMap.straight()
        pose = track_map.default_pose()
        st.caption("The camera stands at the start of the track, looking along it.")
    gauge_col, head_col = st.columns(2)
    gauge = gauge_col.number_input(
        "Gauge (m)", 0.35, 2.9, 1.435, step=0.001, format="%.3f", key=state.REPROJECT_GAUGE
    )
    rail_head = head_col.number_input(
        "Rail head width (m)",
        0.01,
        0.29,
        0.07,
        step=0.005,
        format="%.3f",
        key=state.REPROJECT_RAIL_HEAD,
    )
    return TrackChoice(track_map, pose, float(gauge), float(rail_head))


def pose_input(track_map: TrackMap, map_id: str) -> Pose | GeoPose:
    """Where the train stands: lat/lon/heading (GeoJSON) or x/y/heading (CSV), default the start.

    Args:
        track_map: the uploaded map.
        map_id: identifies the upload, so a new map starts from its own default pose.
    """
    default = track_map.default_pose()
    digest = hashlib.sha1(map_id.encode()).hexdigest()[:8]
    columns = st.columns(3)
    if isinstance(default, GeoPose):
        names = (
            ("Latitude (deg)", default.lat_deg, "%.7f"),
            ("Longitude (deg)", default.lon_deg, "%.7f"),
            ("Heading (deg clockwise from north)", default.heading_deg, "%.2f"),
        )
    else:
        names = (
            ("x (m)", default.x_m, "%.3f"),
            ("y (m)", default.y_m, "%.3f"),
            ("Heading (deg clockwise from +y)", default.heading_deg, "%.2f"),
        )
    values = [
        column.number_input(
            label, value=float(value), format=fmt, key=f"{state.REPROJECT_POSE}_{i}_{digest}"
        )
        for i, (column, (label, value, fmt)) in enumerate(zip(columns, names, strict=True))
    ]
    with common.user_errors("Invalid pose"):
        return GeoPose(*values) if isinstance(default, GeoPose) else Pose(*values)


@st.fragment
def live_view(camera: Camera, choice: TrackChoice, picture: Picture | None) -> None:
    """Mounting sliders, the mask over the image, downloads and the hand-over buttons.

    A fragment: moving a slider reprojects and redraws only this part of the page.
    """
    columns = st.columns(len(_MOUNTING) + 1)
    mounting = {
        field: column.slider(label, low, high, step=step, help=text, key=_key(field))
        for column, (field, (label, low, high, step, text)) in zip(
            columns, _MOUNTING.items(), strict=False
        )
    }
    opacity = columns[-1].slider("Overlay opacity", 0.0, 1.0, 0.45, key=state.REPROJECT_OPACITY)
    with common.user_errors("Could not reproject the track"):
        camera = replace(camera, **mounting)
        image = None if picture is None else picture.image
        view = cache.reprojection(
            camera,
            choice.track_map,
            choice.pose,
            choice.gauge_m,
            choice.rail_head_m,
            image,
            opacity,
        )
    height, width = view.mask.shape
    if abs(width * camera.height - height * camera.width) > 0.01 * width * camera.height:
        st.warning(
            f"The image is {width}x{height}, the camera's frame {camera.width}x{camera.height}: "
            "another aspect ratio, so the frame is stretched to fit. Check the intrinsics."
        )
    st.image(view.overlay, width="stretch")
    st.caption(
        f"{int(view.mask.sum())} rail pixels of {width}x{height} from {view.num_tracks} track(s)"
        + ("" if picture is None else f" over {picture.name}")
    )
    if not view.mask.any():
        st.warning("No track in view: check the pose (heading), the pitch and the height.")
    _outputs(view, camera, picture)


def _outputs(view: ReprojectionView, camera: Camera, picture: Picture | None) -> None:
    stem = "reprojected" if picture is None else Path(picture.name).stem
    mask_col, camera_col, detect_col, label_col = st.columns(4)
    mask_col.download_button(
        "Download mask PNG",
        cache.mask_png(view.mask),
        file_name=f"{stem}_mask.png",
        mime="image/png",
        on_click="ignore",
    )
    camera_col.download_button(
        "Download camera TOML",
        camera_to_toml(camera),
        file_name="camera.toml",
        mime="application/toml",
        on_click="ignore",
        help="The camera with the nudged mounting; `python -m core reproject --camera` reads it.",
    )
    handover = _handover(view, picture)
    if detect_col.button("Use in Detect", key=state.REPROJECT_USE_DETECT, type="primary"):
        state.set_reprojected_for_detect(handover)
        st.success(
            "Handed to the Detect page: there, pick the image 'From the Reproject page' (or any "
            f"{view.mask.shape[1]}x{view.mask.shape[0]} image) and the rail mask 'Reprojected'."
        )
    if label_col.button("Use in Label", key=state.REPROJECT_USE_LABEL):
        state.set_reprojected_for_label(handover)
        st.success("Handed to the Label page: 'Pre-label: reprojected mask' there uses it.")


def _handover(view: ReprojectionView, picture: Picture | None) -> state.Reprojected:
    digest = hashlib.sha1(view.mask.tobytes()).hexdigest()[:16]
    if picture is None:
        return state.Reprojected("", "", view.mask, None, digest)
    return state.Reprojected(picture.name, picture.key, view.mask, picture.image, digest)
