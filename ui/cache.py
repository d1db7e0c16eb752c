"""Every Streamlit cache of the app, each around one core call (plus thin keying wrappers).

Models are `st.cache_resource` (one object per process, shared by all sessions, never mutated: K and
theta are passed per call). Per-input results are `st.cache_data` with bounded `max_entries`
(copies per session, so a user cannot change another's arrays). Core is imported inside the
functions so the app starts, and says what is missing, while parts of core are still absent.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import streamlit as st

if TYPE_CHECKING:
    from core.compare import ComparePlan, Comparison
    from core.detect.localise import Localisation
    from core.detect.pipeline import LocalDetector, ScoreResult
    from core.geometry.camera import Camera
    from core.geometry.trackmap import GeoPose, Pose, TrackMap
    from core.label import LabelEntry, LabelFolder
    from core.teach import PipelineStep

# Shown images are shrunk to this width: the browser displays at most ~1000 px per panel, and a
# full-resolution 1920x1080 PNG per panel would make every slider move ship megabytes.
DISPLAY_WIDTH_PX = 960
PANEL_WIDTH_PX = 480
MASK_COLOUR = (0, 140, 255)


@dataclass(frozen=True, slots=True)
class SampleSpec:
    """A demo image generated from the embedded railway world.

    Attributes:
        label: what the picker's caption says.
        seed: world seed (the same seed gives the same image).
        with_obstacle: paste an obstacle on the track.
        is_crop: a 224 px track crop as in the paper's FishyRails (an obstacle crop, or its clean
            twin: the same window rendered without it) instead of a 1920x1080 frame.
    """

    label: str
    seed: int
    with_obstacle: bool
    is_crop: bool


SAMPLES: dict[str, SampleSpec] = {
    # The ids are the values of the ?sample= URL parameter, so they are short and readable.
    "crop-1-obstacle": SampleSpec("224 px track crop with an obstacle", 11, True, True),
    "crop-1-clear": SampleSpec("the same crop without the obstacle", 11, False, True),
    "crop-2-obstacle": SampleSpec("224 px track crop with an obstacle", 12, True, True),
    "crop-2-clear": SampleSpec("the same crop without the obstacle", 12, False, True),
    "frame-1-obstacle": SampleSpec("1920x1080 frame with an obstacle", 21, True, False),
    "frame-2-clear": SampleSpec("1920x1080 frame, clear track", 22, False, False),
    "frame-3-obstacle": SampleSpec("1920x1080 frame with an obstacle", 23, True, False),
}


@dataclass(frozen=True, slots=True)
class Picture:
    """The image a page works on.

    Attributes:
        name: file or sample name, for captions and download names.
        key: identity of the content (sample id or upload digest), for resetting edits.
        image: (H, W, 3) uint8 RGB.
        exact_mask: (H, W) uint8 {0, 1} from the world for samples, else None.
        obstacle_box: (l, t, r, b) exclusive of the pasted obstacle for samples, else None.
    """

    name: str
    key: str
    image: np.ndarray
    exact_mask: np.ndarray | None = None
    obstacle_box: tuple[int, int, int, int] | None = None


@dataclass(frozen=True, slots=True)
class DetectionViews:
    """Everything the Detect page shows for one (image, mask, weights, K, theta, opacity).

    Attributes:
        localisation: the core result (density, regions, ...).
        steps: the Figure 3 panels, shrunk to `PANEL_WIDTH_PX`.
        overlay: (h, w, 3) uint8 detections over the image, shrunk to `DISPLAY_WIDTH_PX`.
        detections_json: the detections and the settings that produced them, as JSON text.
        regions: one dict per detected region (centroid, box, area, peak) for a table.
    """

    localisation: Localisation
    steps: list[PipelineStep]
    overlay: np.ndarray
    detections_json: str
    regions: list[dict[str, Any]]


# ---------------------------------------------------------------------------------------------
# Weights and models


@st.cache_data(ttl=60, show_spinner=False)
def _detector_cards() -> list[tuple[str, dict[str, Any]]]:
    """(name, card) of every installed weights with a receptive field (local nets, PatchDiffs).

    Cached like the lists built from it, so a sidebar refresh reads the cards once, not once per
    list.
    """
    from core.io.weights import list_weights, load_card

    found = []
    for name in list_weights():
        try:
            card = load_card(name)
        except (FileNotFoundError, ValueError):
            continue  # a broken card must not take the picker down; loading it says why
        if card.get("receptive_field"):
            found.append((name, card))
    return found


@st.cache_data(ttl=60, show_spinner=False)
def local_weight_names() -> list[str]:
    """Local-detector weights (a receptive field, no auto-encoder), sorted by K_p."""
    from core.detect.reconstruction import autoencoder_name

    ranked = [
        (int(card["receptive_field"]), name)
        for name, card in _detector_cards()
        if not autoencoder_name(card)
    ]
    return [name for _, name in sorted(ranked)]


@st.cache_data(ttl=60, show_spinner=False)
def detector_weight_names() -> list[str]:
    """Every detector the sidebar offers: local, then PatchDiff, then the error baselines.

    The baselines (``ae_mse_error``, ``ae_ssim_error``) are offered when their auto-encoder is
    installed.
    """
    from core.detect.reconstruction import ERROR_DETECTORS, autoencoder_name
    from core.io.weights import list_weights

    global_names = sorted(name for name, card in _detector_cards() if autoencoder_name(card))
    installed = set(list_weights())
    baselines = [name for name, (ae, _) in ERROR_DETECTORS.items() if ae in installed]
    return local_weight_names() + global_names + baselines


@st.cache_data(ttl=60, show_spinner=False)
def weight_card(name: str) -> dict[str, Any]:
    """The card detector `name` answers with (`core.detect.reconstruction.detector_card`)."""
    from core.detect.reconstruction import detector_card

    return detector_card(name)


def forget_weight_lists() -> None:
    """Drop the cached weights lists, so the picker shows weights written a moment ago."""
    for cached in (_detector_cards, local_weight_names, detector_weight_names):
        cached.clear()


def weights_version(name: str) -> str:
    """The sha256 on the weights' card: part of every cache key that depends on the weights.

    Retrained weights under the same name then get fresh models and maps (within the card
    cache's 60 s) instead of stale ones, without restarting the server. A global detector's
    version includes its auto-encoder's, which can be retrained on its own.
    """
    from core.detect.reconstruction import autoencoder_name

    card = weight_card(name)
    version = str(card.get("sha256", ""))
    needed = autoencoder_name(card)
    if needed and needed != name:
        version += "+" + str(weight_card(needed).get("sha256", ""))
    return version


def detector(name: str) -> LocalDetector:
    """The process-wide `LocalDetector` for weights `name`; shared by all sessions, never mutate."""
    return _detector(name, weights_version(name))


@st.cache_resource(show_spinner="Loading the detector...", max_entries=8)
def _detector(name: str, version: str) -> LocalDetector:
    import torch

    # Several sessions share a few cores; one intra-op thread pool per process is plenty.
    torch.set_num_threads(max(1, min(4, torch.get_num_threads())))
    from core.detect.reconstruction import autoencoder_name, detector_from_weights

    # A global detector shares the process-wide auto-encoder with the Compare page: one copy each.
    needed = autoencoder_name(weight_card(name))
    return detector_from_weights(name, autoencoder=autoencoder(needed) if needed else None)


# ---------------------------------------------------------------------------------------------
# Inputs


@st.cache_data(max_entries=8, show_spinner="Rendering a crop of the embedded world...")
def _fishy_pair(seed: int) -> dict[bool, tuple]:
    """One FishyRails-style crop of the world with an obstacle and its clean twin, by `seed`."""
    import tempfile

    from core.data.folder import FolderDataset
    from core.data.synth import write_fishy

    with tempfile.TemporaryDirectory(prefix="railsight-sample-") as folder:
        write_fishy(folder, 1, seed)
        pair = {}
        for sample in FolderDataset(folder):
            # write_fishy names the obstacle crop f..., its clean twin c... (see core.data.synth).
            pair[sample.name.startswith("f")] = (sample.image, sample.rail_mask, sample.box)
    return pair


@st.cache_data(max_entries=8, show_spinner="Rendering a frame of the embedded world...")
def _demo_frame(seed: int, with_obstacle: bool) -> tuple:
    from core.data.synth import make_demo_frame

    frame = make_demo_frame(seed, with_obstacle=with_obstacle)
    return frame.image, frame.rail_mask, frame.obstacle_box


def sample(sample_id: str) -> Picture:
    """Sample `sample_id` (a key of `SAMPLES`), rendered by the embedded world on first use."""
    spec = SAMPLES[sample_id]
    if spec.is_crop:
        pair = _fishy_pair(spec.seed)
        if spec.with_obstacle not in pair:
            raise ValueError(
                f"the world gave no {'obstacle' if spec.with_obstacle else 'clean'} "
                f"crop for seed {spec.seed}"
            )
        image, mask, box = pair[spec.with_obstacle]
    else:
        image, mask, box = _demo_frame(spec.seed, spec.with_obstacle)
    return Picture(sample_id, sample_id, image, mask, box)


@st.cache_data(max_entries=8, show_spinner=False)
def decode_image(data: bytes, name: str) -> Picture:
    """Decode uploaded bytes into a `Picture`.

    Raises:
        ImageError: not a readable image, or too large.
    """
    import hashlib

    from core.io.images import read_image

    image = read_image(data)
    return Picture(name, "upload-" + hashlib.sha256(data).hexdigest()[:16], image)


@st.cache_data(max_entries=8, show_spinner=False)
def decode_mask(data: bytes, shape: tuple[int, int]) -> np.ndarray:
    """Decode an uploaded rail mask of exactly `shape` (H, W).

    Raises:
        ImageError: unreadable, or of another size.
    """
    from core.io.images import read_mask

    return read_mask(data, expected_shape=shape)


@st.cache_data(max_entries=8, show_spinner="Proposing a rail mask...")
def propose_mask(image: np.ndarray, proposer: str | None = None) -> np.ndarray:
    """The rail mask `core detect` looks in for `image`: (H, W) uint8 {0, 1}.

    Args:
        image: (H, W, 3) uint8 RGB.
        proposer: rail-mask weights, name or path: the proposer a detector names
            (`detector_proposer`); None is the shipped one.
    """
    from core.detect.pipeline import DEFAULT_PROPOSER, propose_rail_mask

    return propose_rail_mask(image, proposer or DEFAULT_PROPOSER)


def detector_proposer(weights: str | None) -> str:
    """The proposer detector `weights` proposes with (`core.detect.pipeline.card_proposer`).

    None (no detector on the page, e.g. Label) or an unreadable card: the shipped one.
    """
    from core.detect.pipeline import DEFAULT_PROPOSER, card_proposer

    if weights is None:
        return DEFAULT_PROPOSER
    try:
        return card_proposer(weight_card(weights))
    except (FileNotFoundError, ValueError):
        return DEFAULT_PROPOSER


# ---------------------------------------------------------------------------------------------
# Scoring and localisation


def score(weights: str, image: np.ndarray, rail_mask: np.ndarray) -> ScoreResult:
    """Score `image` inside `rail_mask` with the local detector `weights`, with a progress bar.

    Args:
        weights: shipped weights name.
        image: (H, W, 3) uint8; crops (<= 512 px) are scored whole, frames along the track.
        rail_mask: (H, W) uint8 {0, 1}, the rail mask E.

    Returns:
        The core `ScoreResult` (anomaly map s, coverage, mask used).
    """
    return _score(weights, weights_version(weights), image, rail_mask)


@st.cache_data(max_entries=8, show_spinner=False)
def _score(weights: str, version: str, image: np.ndarray, rail_mask: np.ndarray) -> ScoreResult:
    # The bar is created inside the cached function on purpose: Streamlit replays what a cached
    # function drew, and a bar owned by the caller could not be replayed.
    holder = st.empty()
    bar = holder.progress(0.0, text="Scoring the track...")

    def progress(done: int, total: int) -> None:
        bar.progress(min(1.0, done / max(total, 1)), text=f"Scoring crop {done} of {total}")

    result = detector(weights).score(image, rail_mask, progress=progress)
    holder.empty()
    return result


def detection_views(
    weights: str,
    image: np.ndarray,
    rail_mask: np.ndarray,
    density_kernel: int,
    threshold: float,
    opacity: float,
) -> DetectionViews:
    """Localise on the cached anomaly map and build every view of the Detect page.

    The large downloads (full-resolution overlay, anomaly map) are not built here but when a
    download is clicked (`ui.detect.detection_downloads`), so cached entries stay small.

    Args:
        weights: shipped weights name.
        image: (H, W, 3) uint8.
        rail_mask: (H, W) uint8 {0, 1}.
        density_kernel: K, odd, px.
        threshold: theta in [0, 1).
        opacity: tint of the detection overlay in [0, 1].
    """
    version = weights_version(weights)
    return _detection_views(weights, version, image, rail_mask, density_kernel, threshold, opacity)


# Each entry holds full-resolution density maps (16 MB for a 1920x1080 frame): keep few.
@st.cache_data(max_entries=8, show_spinner=False)
def _detection_views(
    weights: str,
    version: str,
    image: np.ndarray,
    rail_mask: np.ndarray,
    density_kernel: int,
    threshold: float,
    opacity: float,
) -> DetectionViews:
    from core.detect.pipeline import localise_score
    from core.teach import pipeline_steps, shrink_to_width

    scored = score(weights, image, rail_mask)
    found = localise_score(scored, density_kernel, threshold)
    steps = pipeline_steps(
        image,
        scored.anomaly_map,
        scored.rail_mask,
        found,
        density_kernel=density_kernel,
        threshold=threshold,
        coverage=scored.coverage,
        opacity=opacity,
    )
    overlay = steps[-1].image
    shown = [
        type(step)(step.title, step.explanation, shrink_to_width(step.image, PANEL_WIDTH_PX))
        for step in steps
    ]
    report = {
        "weights": weights,
        "image_size": [int(image.shape[1]), int(image.shape[0])],
        "mask_source": scored.mask_source,
        "density_kernel": density_kernel,
        "threshold": threshold,
        **found.to_json(),
    }
    regions = [
        {
            "centroid x": r.centroid_xy[0],
            "centroid y": r.centroid_xy[1],
            "box (l, t, r, b)": str(tuple(r.box)),
            "area px": r.area_px,
            "peak density": round(r.peak, 3),
        }
        for r in found.regions
    ]
    return DetectionViews(
        localisation=found,
        steps=shown,
        overlay=shrink_to_width(overlay, DISPLAY_WIDTH_PX),
        detections_json=json.dumps(report, indent=2),
        regions=regions,
    )


@st.cache_data(max_entries=16, show_spinner=False)
def mask_canvas_background(
    image: np.ndarray, rail_mask: np.ndarray, size: tuple[int, int], opacity: float
) -> np.ndarray:
    """The image with the rail mask tinted on it, resized to the canvas `size` (w, h)."""
    from core import viz
    from core.mask_edit import resize_for_canvas

    # Blue, not green: green is the colour of pending "add" strokes drawn on top of it.
    tinted = viz.mask_overlay(image, rail_mask, opacity=opacity, colour=MASK_COLOUR)
    return resize_for_canvas(tinted, size)


@st.cache_data(max_entries=16, show_spinner=False)
def mask_png(rail_mask: np.ndarray) -> bytes:
    """The rail mask as a 0/255 PNG (what the mask upload accepts back)."""
    from core.io.images import encode_png

    return encode_png((rail_mask > 0).astype(np.uint8) * 255)


# ---------------------------------------------------------------------------------------------
# Teach page


@st.cache_data(max_entries=16, show_spinner=False)
def receptive_field_view(
    image: np.ndarray, xy: tuple[int, int], receptive_fields: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """The image with one square per K_p around `xy`, and the sheet of the patches there.

    Returns:
        The marked image (shrunk to `DISPLAY_WIDTH_PX`) and `core.teach.patch_sheet`'s image.
    """
    from core.teach import draw_receptive_fields, patch_sheet, shrink_to_width

    marked = shrink_to_width(draw_receptive_fields(image, xy, receptive_fields), DISPLAY_WIDTH_PX)
    return marked, patch_sheet(image, xy, receptive_fields)


def maps_by_receptive_field(
    weights_names: tuple[str, ...], image: np.ndarray, rail_mask: np.ndarray
) -> np.ndarray:
    """The anomaly maps of several local detectors side by side on one image (H', W', 3) uint8."""
    versions = tuple(weights_version(name) for name in weights_names)
    return _maps_by_receptive_field(weights_names, versions, image, rail_mask)


@st.cache_data(max_entries=8, show_spinner="Scoring with every receptive field...")
def _maps_by_receptive_field(
    weights_names: tuple[str, ...],
    versions: tuple[str, ...],
    image: np.ndarray,
    rail_mask: np.ndarray,
) -> np.ndarray:
    from core import viz
    from core.teach import shrink_to_width, side_by_side

    tiles, captions = [], []
    tile_width = max(160, min(PANEL_WIDTH_PX, 1400 // max(1, len(weights_names))))
    for name in weights_names:
        scored = score(name, image, rail_mask)
        visual = viz.anomaly_visual(scored.anomaly_map, scored.rail_mask, scored.coverage)
        tiles.append(shrink_to_width(visual, tile_width))
        captions.append(f"K_p = {detector(name).receptive_field} px")
    return side_by_side(tiles, captions)


def teach_steps(
    weights: str, image: np.ndarray, rail_mask: np.ndarray, density_kernel: int, threshold: float
) -> list[PipelineStep]:
    """The pipeline panels for the Teach page (display size)."""
    return detection_views(weights, image, rail_mask, density_kernel, threshold, 0.5).steps


# ---------------------------------------------------------------------------------------------
# Evaluate page


@st.cache_data(max_entries=64, show_spinner=False)
def dataset_image(path: str) -> np.ndarray:
    """Read one dataset image for display (shrunk to a panel)."""
    from core.io.images import read_image
    from core.teach import shrink_to_width

    return shrink_to_width(read_image(path), PANEL_WIDTH_PX)


# ---------------------------------------------------------------------------------------------
# Label page

# Committed masks under the canvas: rail in the Detect page's blue, obstacles in red (the inks
# drawn on top are green/magenta for rail and orange/black for obstacles).
LABEL_OBSTACLE_TINT = (255, 40, 40)
RAIL_MARKER_RADIUS_PX = 4


@st.cache_data(ttl=10, show_spinner=False)
def label_folders(root: str) -> list[str]:
    """Folders under the data root that hold images (`core.label.find_image_folders`)."""
    from core.label import find_image_folders

    return find_image_folders(root)


def label_entries(folder: LabelFolder) -> list[LabelEntry]:
    """The folder's images with their status; re-read whenever the folder changes.

    Keyed on the folder's mtime: every save renames files into it, which changes the mtime, so
    another annotator's save shows up at the next rerun (and at the latest after the 30 s ttl).
    """
    import os

    stamp = os.stat(folder.path).st_mtime_ns
    return _label_entries(str(folder.data_root), str(folder.path), stamp)


@st.cache_data(ttl=30, max_entries=16, show_spinner=False)
def _label_entries(root: str, path: str, stamp: int) -> list[LabelEntry]:
    from core.label import LabelFolder

    return LabelFolder(root, path).entries()


def label_image(folder: LabelFolder, name: str) -> np.ndarray:
    """The image `name` of `folder` ((H, W, 3) uint8), cached per file version (mtime)."""
    path = folder.image_path(name)
    return _label_image(str(folder.data_root), str(folder.path), name, path.stat().st_mtime_ns)


@st.cache_data(max_entries=8, show_spinner=False)
def _label_image(root: str, path: str, name: str, stamp: int) -> np.ndarray:
    from core.label import LabelFolder

    return LabelFolder(root, path).read_image(name)


@st.cache_data(max_entries=16, show_spinner=False)
def label_canvas_background(
    image: np.ndarray,
    layers: np.ndarray,
    left_rail: tuple[tuple[float, float], ...],
    right_rail: tuple[tuple[float, float], ...],
    size: tuple[int, int],
    opacity: float,
) -> np.ndarray:
    """The canvas background: the image, the rail and obstacle masks tinted on it, rail points.

    Args:
        image: (H, W, 3) uint8.
        layers: (2, H, W) uint8 {0, 1}: rail mask, obstacle mask.
        left_rail: points (x, y) clicked on the left rail, image px.
        right_rail: points on the right rail.
        size: (width, height) of the canvas.
        opacity: of the mask tints; 0 shows the bare image.

    Returns:
        (height, width, 3) uint8.
    """
    from skimage.draw import disk

    from core import viz
    from core.mask_edit import LEFT_RAIL_COLOUR, RIGHT_RAIL_COLOUR, resize_for_canvas

    shown = image
    if opacity > 0:
        shown = viz.mask_overlay(shown, layers[0], opacity=opacity, colour=MASK_COLOUR)
        shown = viz.mask_overlay(shown, layers[1], opacity=opacity, colour=LABEL_OBSTACLE_TINT)
    background = resize_for_canvas(shown, size).copy()
    scale_x, scale_y = size[0] / image.shape[1], size[1] / image.shape[0]
    for points, colour in ((left_rail, LEFT_RAIL_COLOUR), (right_rail, RIGHT_RAIL_COLOUR)):
        for x, y in points:
            centre = ((y + 0.5) * scale_y, (x + 0.5) * scale_x)  # (row, col), canvas px
            outline = disk(centre, RAIL_MARKER_RADIUS_PX + 1.5, shape=background.shape[:2])
            background[outline] = (0, 0, 0)
            background[disk(centre, RAIL_MARKER_RADIUS_PX, shape=background.shape[:2])] = colour
    return background


# ---------------------------------------------------------------------------------------------
# Reproject page


@dataclass(frozen=True, slots=True)
class ReprojectionView:
    """What the Reproject page shows for one camera, track map, pose and image.

    Attributes:
        mask: (H, W) uint8 {0, 1} at the image's size (the camera's frame without an image).
        overlay: (h, w, 3) uint8 the mask tinted over the image (or black), display size.
        num_tracks: tracks of the map in view range (`core.geometry.trackmap.tracks_ahead`).
    """

    mask: np.ndarray
    overlay: np.ndarray
    num_tracks: int


@st.cache_data(max_entries=8, show_spinner=False)
def calibration(data: bytes, name: str) -> Camera:
    """An uploaded calibration file as a `Camera` (`core.geometry.calibration.read_camera`)."""
    from core.geometry.calibration import read_camera

    return read_camera(data, name=name)


@st.cache_data(max_entries=8, show_spinner=False)
def track_map(data: bytes, name: str) -> TrackMap:
    """An uploaded CSV / GeoJSON track map (`core.geometry.trackmap.read_track_map`)."""
    from core.geometry.trackmap import read_track_map

    return read_track_map(data, name=name)


@st.cache_data(max_entries=32, show_spinner=False)
def reprojection(
    camera: Camera,
    track_map: TrackMap,
    pose: Pose | GeoPose,
    gauge_m: float,
    rail_head_m: float,
    image: np.ndarray | None,
    opacity: float,
) -> ReprojectionView:
    """The rail mask of `track_map` seen from `pose` by `camera`, and its overlay on `image`."""
    from core import viz
    from core.geometry.trackmap import reproject, tracks_ahead
    from core.teach import shrink_to_width

    tracks = tracks_ahead(track_map, pose, gauge_m=gauge_m, rail_head_m=rail_head_m)
    size = (camera.width, camera.height) if image is None else (image.shape[1], image.shape[0])
    mask = reproject(camera, tracks, size)
    background = np.zeros((size[1], size[0], 3), np.uint8) if image is None else image
    overlay = viz.mask_overlay(background, mask, opacity=opacity, colour=MASK_COLOUR)
    return ReprojectionView(mask, shrink_to_width(overlay, DISPLAY_WIDTH_PX), len(tracks))


# ---------------------------------------------------------------------------------------------
# Compare page: reconstructions once per (auto-encoder, image), maps once per (detector, image);
# only `comparison` (the localisation at K and theta) runs again when a slider moves.


@st.cache_data(ttl=60, show_spinner=False)
def global_weight_cards() -> dict[str, dict[str, Any]]:
    """The cards of the installed auto-encoders and PatchDiffs (shipped and the user's), by name.

    Re-read at most every 60 s, so weights that a training run finishes show up without a restart.
    """
    from core.compare import is_global_card
    from core.io.weights import list_weights, load_card

    cards = {}
    for name in list_weights():
        try:
            card = load_card(name)
        except (FileNotFoundError, ValueError):
            continue  # a broken card must not take the page down; loading it says why
        if is_global_card(card):
            cards[name] = card
    return cards


def compare_plan(local: str | None) -> ComparePlan:
    """What the Compare page shows: `core.compare.plan_comparison` on the installed weights."""
    from core.compare import plan_comparison

    return plan_comparison(global_weight_cards(), local)


def autoencoder(name: str) -> Any:
    """The process-wide auto-encoder `name` (eval mode); shared by all sessions, never mutate."""
    return _autoencoder(name, weights_version(name))


@st.cache_resource(show_spinner="Loading the auto-encoder...", max_entries=8)
def _autoencoder(name: str, version: str) -> Any:
    import torch

    from core.detect.reconstruction import load_autoencoder

    torch.set_num_threads(max(1, min(4, torch.get_num_threads())))
    return load_autoencoder(name).model


def reconstruction(autoencoder_name: str, image: np.ndarray) -> np.ndarray:
    """The auto-encoder's reconstruction of `image`: (H, W, 3) uint8, computed once per image."""
    return _reconstruction(autoencoder_name, weights_version(autoencoder_name), image)


@st.cache_data(max_entries=32, show_spinner="Reconstructing the image...")
def _reconstruction(name: str, version: str, image: np.ndarray) -> np.ndarray:
    from core.compare import reconstruct_image

    return reconstruct_image(autoencoder(name), image)


def patchdiff_map(name: str, autoencoder_name: str, image: np.ndarray) -> np.ndarray:
    """PatchDiff `name`'s anomaly map of `image` ((H, W) float32 in [0, 1]), once per image.

    It compares `image` with the cached `reconstruction` by `autoencoder_name` (the one its card
    names), so the auto-encoder runs once per image for all the page's panels.
    """
    versions = (weights_version(name), weights_version(autoencoder_name))
    return _patchdiff_map(name, autoencoder_name, versions, image)


@st.cache_data(max_entries=32, show_spinner="Comparing image and reconstruction...")
def _patchdiff_map(
    name: str, autoencoder_name: str, versions: tuple[str, str], image: np.ndarray
) -> np.ndarray:
    from core.compare import patchdiff_map as compute

    return compute(detector(name), image, reconstruction(autoencoder_name, image))


def comparison(
    plan: ComparePlan,
    image: np.ndarray,
    rail_mask: np.ndarray,
    density_kernel: int,
    threshold: float,
) -> Comparison:
    """Every panel of the Compare page at (K, theta), from the cached reconstructions and maps.

    Args:
        plan: what to show (`compare_plan`, less what failed to load).
        image: (H, W, 3) uint8, crop-sized.
        rail_mask: (H, W) uint8 {0, 1}.
        density_kernel: K, odd, px, shared by every map.
        threshold: theta in [0, 1), shared.
    """
    versions = tuple(weights_version(name) for name in plan.weight_names)
    return _comparison(plan, versions, image, rail_mask, density_kernel, threshold)


# An entry holds a handful of crop-sized panels and densities (a few MB).
@st.cache_data(max_entries=16, show_spinner=False)
def _comparison(
    plan: ComparePlan,
    versions: tuple[str, ...],
    image: np.ndarray,
    rail_mask: np.ndarray,
    density_kernel: int,
    threshold: float,
) -> Comparison:
    from core.compare import build_comparison

    reconstructions = {name: reconstruction(name, image) for name in plan.autoencoders}
    maps = {name: patchdiff_map(name, ae, image) for name, ae in plan.patchdiffs}
    if plan.local:
        maps[plan.local] = score(plan.local, image, rail_mask).anomaly_map
    return build_comparison(
        image, rail_mask, plan, reconstructions, maps, density_kernel, threshold
    )


@st.cache_data(max_entries=16, show_spinner=False)
def track_crops(rail_mask: np.ndarray) -> list:
    """The crops along the tracks of a frame's rail mask (`core.compare.track_crops`)."""
    from core.compare import track_crops as boxes

    return boxes(rail_mask)


def clear_all() -> None:
    """Empty every cache (tests call this between app runs)."""
    st.cache_data.clear()
    st.cache_resource.clear()
