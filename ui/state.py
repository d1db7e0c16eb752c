"""Every session-state key of the app, with typed accessors; pages never touch raw string keys.

Keys bound to the URL (``bind="query-params"``) are the settings a shared link must reproduce:
the weights, K, theta, the sample and the overlay opacity. Streamlit uses a widget's key as its
query-parameter name, so these constants are also the URL's vocabulary.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import streamlit as st

from core.io.weights import DEFAULT_DETECTOR
from core.label import LabelDraft
from core.mask_edit import MaskHistory

# Bound to query parameters (short, since they appear in links).
WEIGHTS = "weights"
DENSITY_KERNEL = "K"
THRESHOLD = "theta"
SAMPLE = "sample"
OPACITY = "opacity"

# Plain widget keys.
IMAGE_SOURCE = "image_source"
UPLOAD = "upload"
MASK_SOURCE = "mask_source"
MASK_UPLOAD = "mask_upload"
MASK_TOOL = "mask_tool"
BRUSH_SIZE = "brush_size"
TEACH_SAMPLE = "teach_sample"
TEACH_CLICK = "teach_click"
TEACH_KERNEL = "teach_K"
TEACH_THRESHOLD = "teach_theta"
EVAL_DATASET = "eval_dataset"
EVAL_GENERATE_COUNT = "eval_generate_count"
EVAL_GENERATE_SEED = "eval_generate_seed"

# Buttons and containers (tests and the browser test find them by these keys).
MASK_APPLY = "mask_apply"
MASK_DISCARD = "mask_discard"
MASK_RESET = "mask_reset"
MASK_UNDO = "mask_undo"
DETECTION_OVERLAY = "detection_overlay"
EVAL_GENERATE = "eval_generate"
EVAL_RUN = "eval_run"
JOB_STOP = "job_stop"
JOB_DISMISS = "job_dismiss"
EVAL_EARLIER = "eval_earlier"
EVAL_OPEN = "eval_open"

# The Compare page (widgets and containers; tests and the browser test find them by these).
COMPARE_KERNEL = "compare_K"
COMPARE_THRESHOLD = "compare_theta"
COMPARE_CROP = "compare_crop"
COMPARE_RECONSTRUCTION = "compare_reconstruction"
COMPARE_VIEW = "compare_view"
COMPARE_SWIPE = "compare_swipe"
COMPARE_ANIMATE = "compare_animate"
COMPARE_SHOW_RECONSTRUCTION = "compare_show_reconstruction"
COMPARE_DOWNLOAD = "compare_download"
COMPARE_CELL_PREFIX = "compare_cell"  # grid cell (r, c): f"{COMPARE_CELL_PREFIX}_{r}_{c}"
COMPARE_SWIPE_VIEW = "compare_swipe_view"

# App-owned values (not widgets).
_EDITED_MASK = "_edited_mask"
_CANVAS_REVISION = "_canvas_revision"
_JOB = "_background_job"
_PENDING_DATASET = "_pending_dataset"
_EVAL_REPORT = "_eval_report"
_CANVAS_PREFIX = "mask_canvas_"

REPO_ROOT = Path(__file__).resolve().parents[1]


def init() -> None:
    """Create the app-owned keys once per session (widgets create their own)."""
    st.session_state.setdefault(_CANVAS_REVISION, 0)


def selected_weights(available: list[str]) -> str | None:
    """The weights chosen in the sidebar, or `DEFAULT_DETECTOR` when none was chosen yet.

    Pages run alone in tests (no sidebar), hence the fallback.
    """
    chosen = st.session_state.get(WEIGHTS)
    if chosen in available:
        return chosen
    if DEFAULT_DETECTOR in available:
        return DEFAULT_DETECTOR
    return available[0] if available else None


@dataclass(slots=True)
class EditedMask:
    """The rail mask being corrected for one image and one mask source.

    Attributes:
        base_key: identifies the image and the source the mask started from; a new key starts over.
        base: (H, W) uint8 {0, 1}, the mask as the source gave it.
        mask: (H, W) uint8 {0, 1}, the committed corrections applied.
        history: earlier committed masks, for undo.
    """

    base_key: str
    base: np.ndarray
    mask: np.ndarray
    history: MaskHistory = field(default_factory=MaskHistory)

    def commit(self, new_mask: np.ndarray) -> None:
        """Make `new_mask` the current mask, remembering the old one for undo."""
        self.history.push(self.mask)
        self.mask = new_mask

    def undo(self) -> bool:
        """Return to the previous committed mask; False when there is nothing to undo."""
        previous = self.history.pop()
        if previous is None:
            return False
        self.mask = previous
        return True

    def reset(self) -> None:
        """Go back to the source's mask (undoable)."""
        self.commit(self.base.copy())


def edited_mask(base_key: str, base: np.ndarray) -> EditedMask:
    """The session's mask under correction; restarted when the image or the mask source changes."""
    current = st.session_state.get(_EDITED_MASK)
    if not isinstance(current, EditedMask) or current.base_key != base_key:
        current = EditedMask(base_key=base_key, base=base, mask=base.copy())
        st.session_state[_EDITED_MASK] = current
        next_canvas()
    return current


def canvas_key() -> str:
    """Key of the current drawing canvas; a new key gives an empty canvas."""
    return f"{_CANVAS_PREFIX}{st.session_state.get(_CANVAS_REVISION, 0)}"


def next_canvas() -> None:
    """Drop the strokes on the canvas (after they were applied or discarded)."""
    old = canvas_key()
    st.session_state[_CANVAS_REVISION] = st.session_state.get(_CANVAS_REVISION, 0) + 1
    st.session_state.pop(old, None)


@dataclass(slots=True)
class BackgroundJob:
    """A ``python -m core ...`` subprocess started from the Evaluate page.

    Attributes:
        kind: "evaluate" or "generate".
        args: the arguments after ``python -m core``.
        process: the running child; the Streamlit process never does the work itself.
        data_dir: the dataset evaluated or generated.
        report_path: the JSON report an evaluation writes, else None.
        progress_path: the JSON-lines progress file (``{"done", "total"}``) it appends to, or None.
        log_path: the child's stdout and stderr.
        started: ``time.time()`` at start.
    """

    kind: str
    args: list[str]
    process: subprocess.Popen
    data_dir: Path
    report_path: Path | None
    progress_path: Path | None
    log_path: Path
    started: float

    @property
    def finished(self) -> bool:
        return self.process.poll() is not None

    def log_tail(self, num_chars: int = 2000) -> str:
        """The end of the child's output, for error messages."""
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")[-num_chars:]
        except OSError:
            return ""


def runs_root() -> Path:
    """Folder for subprocess outputs: ``RAILSIGHT_RUNS_DIR``, else ``runs/`` in the working dir."""
    return Path(os.environ.get("RAILSIGHT_RUNS_DIR", "runs")).resolve()


def start_job(
    kind: str,
    args: list[str],
    *,
    data_dir: Path,
    report_path: Path | None = None,
    progress_path: Path | None = None,
    out_dir: Path | None = None,
    session_key: str = _JOB,
) -> BackgroundJob:
    """Start ``python -m core ARGS`` in the background and remember it for this session.

    `session_key` is the slot it is remembered in: the Evaluate page's job and the Train page's
    adaptation each have their own.

    Raises:
        OSError: the child could not be started.
    """
    if out_dir is None:
        out_dir = runs_root() / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "log.txt"
    with open(log_path, "wb") as log:
        # cwd = the repository, so `-m core` resolves however the app was started.
        process = subprocess.Popen(
            [sys.executable, "-m", "core", *args],
            cwd=REPO_ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    job = BackgroundJob(
        kind, list(args), process, data_dir, report_path, progress_path, log_path, time.time()
    )
    st.session_state[session_key] = job
    return job


def start_evaluation(weights: str, data_dir: Path) -> BackgroundJob:
    """Start ``python -m core evaluate`` on `data_dir`, writing under ``runs/eval-*``.

    The child gets the weights' resolved path, so it evaluates exactly the file the app shows.
    """
    from core.io.weights import resolve_weights

    out_dir = runs_root() / f"eval-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    report_path, progress_path = out_dir / "report.json", out_dir / "progress.jsonl"
    args = ["evaluate", "--weights", str(resolve_weights(weights)), "--data", str(data_dir)]
    args += ["--json", str(report_path), "--progress", str(progress_path)]
    # The app's own process keeps serving sessions; two threads leave it room on a small machine.
    args += ["--threads", "2"]
    return start_job(
        "evaluate",
        args,
        data_dir=data_dir,
        report_path=report_path,
        progress_path=progress_path,
        out_dir=out_dir,
    )


def background_job() -> BackgroundJob | None:
    return st.session_state.get(_JOB)


def clear_background_job() -> None:
    st.session_state.pop(_JOB, None)


def evaluation_report() -> tuple[dict, Path] | None:
    """The report shown on the Evaluate page (parsed JSON) and its dataset folder, if any."""
    return st.session_state.get(_EVAL_REPORT)


def set_evaluation_report(report: dict, data_dir: Path) -> None:
    st.session_state[_EVAL_REPORT] = (report, data_dir)


def set_pending_dataset(relative_path: str) -> None:
    """Ask the dataset picker to show `relative_path` on its next run (e.g. after generating)."""
    st.session_state[_PENDING_DATASET] = relative_path


def take_pending_dataset() -> str | None:
    return st.session_state.pop(_PENDING_DATASET, None)


# ---------------------------------------------------------------------------------------------
# Label page

LABEL_FOLDER = "label_folder"
LABEL_IMAGE = "label_image"
LABEL_TOOL = "label_tool"
LABEL_BRUSH = "label_brush"
LABEL_OPACITY = "label_opacity"
# Buttons (tests and the browser test find them by these keys).
LABEL_SAVE = "label_save"
LABEL_NEXT = "label_next"
LABEL_PREVIOUS = "label_previous"
LABEL_UNDO = "label_undo"
LABEL_REDO = "label_redo"
LABEL_TOGGLE_OVERLAY = "label_toggle_overlay"
LABEL_FILL_RAILS = "label_fill_rails"
LABEL_CLEAR_POINTS = "label_clear_points"
LABEL_PRELABEL = "label_prelabel"
LABEL_PRELABEL_REPROJECTED = "label_prelabel_reprojected"
LABEL_CLEAR_OBSTACLE = "label_clear_obstacle"
LABEL_RELOAD = "label_reload"
LABEL_SAVE_COPY = "label_save_copy"
LABEL_CANVAS_BOX = "label_canvas_box"

_LABEL_DRAFT = "_label_draft"
_LABEL_CANVAS_REVISION = "_label_canvas_revision"
_LABEL_PENDING = "_label_pending"
_LABEL_CURRENT = "_label_current"
_LABEL_IMAGE_KEY = "_label_image_key"
_LABEL_CONFLICT = "_label_conflict"
_LABEL_HIDE_OVERLAY = "_label_hide_overlay"
_LABEL_NOTICE = "_label_notice"
_LABEL_CANVAS_PREFIX = "label_canvas_"


def label_draft() -> LabelDraft | None:
    """The Label page's `core.label.LabelDraft` under edit, or None."""
    return st.session_state.get(_LABEL_DRAFT)


def set_label_draft(draft: LabelDraft | None) -> None:
    """Make `draft` (a `core.label.LabelDraft`, or None) the one under edit; starts a new canvas."""
    if draft is None:
        st.session_state.pop(_LABEL_DRAFT, None)
    else:
        st.session_state[_LABEL_DRAFT] = draft
    next_label_canvas()


def label_canvas_key() -> str:
    """Key of the Label page's canvas; a new key gives an empty canvas."""
    return f"{_LABEL_CANVAS_PREFIX}{st.session_state.get(_LABEL_CANVAS_REVISION, 0)}"


def next_label_canvas() -> None:
    """Drop what is on the Label page's canvas (after it was applied to the draft)."""
    old = label_canvas_key()
    st.session_state[_LABEL_CANVAS_REVISION] = st.session_state.get(_LABEL_CANVAS_REVISION, 0) + 1
    st.session_state.pop(old, None)


def set_label_pending_folder(folder: str) -> None:
    """Ask the folder picker to show `folder` (relative to the data root) on the next run."""
    st.session_state[_LABEL_PENDING] = folder


def take_label_pending_folder() -> str | None:
    return st.session_state.pop(_LABEL_PENDING, None)


def label_current_image(folder: Path) -> str | None:
    """The image shown for `folder` (app-owned: the image picker only displays it)."""
    current = st.session_state.get(_LABEL_CURRENT)
    return current[1] if current is not None and current[0] == folder else None


def set_label_current_image(folder: Path, name: str) -> None:
    st.session_state[_LABEL_CURRENT] = (folder, name)


def label_image_key(version: str) -> str:
    """Key of the image picker for this listing `version` (the statuses and the current image).

    A new listing gives a new picker, so its labels ("rail mask", ...) and its selection are
    redrawn; a kept widget would show the statuses it was created with.
    """
    key = f"{LABEL_IMAGE}_{version}"
    previous = st.session_state.get(_LABEL_IMAGE_KEY)
    if previous is not None and previous != key:
        st.session_state.pop(previous, None)
    st.session_state[_LABEL_IMAGE_KEY] = key
    return key


def label_conflict() -> str | None:
    """The message of the last refused save (`core.label.LabelConflict`), until resolved."""
    return st.session_state.get(_LABEL_CONFLICT)


def set_label_conflict(message: str | None) -> None:
    if message is None:
        st.session_state.pop(_LABEL_CONFLICT, None)
    else:
        st.session_state[_LABEL_CONFLICT] = message


def label_overlay_shown() -> bool:
    return not st.session_state.get(_LABEL_HIDE_OVERLAY, False)


def toggle_label_overlay() -> None:
    st.session_state[_LABEL_HIDE_OVERLAY] = label_overlay_shown()


def set_label_notice(text: str) -> None:
    """A one-off success message shown on the next run (e.g. "Saved a.png")."""
    st.session_state[_LABEL_NOTICE] = text


def take_label_notice() -> str | None:
    return st.session_state.pop(_LABEL_NOTICE, None)


# ---------------------------------------------------------------------------------------------
# Reproject page

REPROJECT_PRESET = "reproject_preset"
REPROJECT_CALIBRATION = "reproject_calibration"
REPROJECT_TRACK_SOURCE = "reproject_track_source"
REPROJECT_TRACK_UPLOAD = "reproject_track_upload"
REPROJECT_RADIUS = "reproject_radius"
REPROJECT_GAUGE = "reproject_gauge"
REPROJECT_RAIL_HEAD = "reproject_rail_head"
REPROJECT_POSE = "reproject_pose"  # prefix: _x / _y / _heading plus the map's digest
# Intrinsics (number inputs) and the mounting (sliders), keyed by `Camera` field name.
REPROJECT_CAMERA_PREFIX = "reproject_camera_"
REPROJECT_PITCH = "reproject_camera_pitch_deg"
REPROJECT_YAW = "reproject_camera_yaw_deg"
REPROJECT_ROLL = "reproject_camera_roll_deg"
REPROJECT_HEIGHT = "reproject_camera_height_m"
REPROJECT_OPACITY = "reproject_opacity"
# Buttons.
REPROJECT_USE_DETECT = "reproject_use_detect"
REPROJECT_USE_LABEL = "reproject_use_label"

# Masks handed from the Reproject page to other pages (a `Reprojected` each).
REPROJECTED_FOR_DETECT = "_reprojected_for_detect"
REPROJECTED_FOR_LABEL = "_reprojected_for_label"
_REPROJECT_NOTICE = "_reproject_notice"


@dataclass(frozen=True, slots=True)
class Reprojected:
    """A rail mask made on the Reproject page, handed over to the Detect or Label page.

    Attributes:
        name: the image's name (upload file name or sample id); "" when there was no image.
        image_key: the image's content identity (`ui.cache.Picture.key`), "" without an image.
        mask: (H, W) uint8 {0, 1}, at the image's size (the camera's frame without an image).
        image: (H, W, 3) uint8 RGB the mask was drawn over, or None.
        mask_key: identity of this mask (a digest), so a new hand-over restarts edits of it.
    """

    name: str
    image_key: str
    mask: np.ndarray
    image: np.ndarray | None = None
    mask_key: str = ""


def set_reprojected_for_detect(reprojected: Reprojected) -> None:
    st.session_state[REPROJECTED_FOR_DETECT] = reprojected


def reprojected_for_detect() -> Reprojected | None:
    """What "Use in Detect" handed over last, or None."""
    value = st.session_state.get(REPROJECTED_FOR_DETECT)
    return value if isinstance(value, Reprojected) else None


def set_reprojected_for_label(reprojected: Reprojected) -> None:
    st.session_state[REPROJECTED_FOR_LABEL] = reprojected


def reprojected_for_label() -> Reprojected | None:
    """What "Use in Label" handed over last, or None."""
    value = st.session_state.get(REPROJECTED_FOR_LABEL)
    return value if isinstance(value, Reprojected) else None


def set_reproject_notice(text: str | None) -> None:
    """A message for the Reproject page's next run (a calibration that could not be read)."""
    if text is None:
        st.session_state.pop(_REPROJECT_NOTICE, None)
    else:
        st.session_state[_REPROJECT_NOTICE] = text


def take_reproject_notice() -> str | None:
    return st.session_state.pop(_REPROJECT_NOTICE, None)


# ---------------------------------------------------------------------------------------------
# Train page: adapting the detector to a line (`python -m core adapt` in the background)

TRAIN_FRAMES = "train_frames"
TRAIN_NAME = "train_name"
TRAIN_STEPS = "train_steps"
TRAIN_PROPOSE = "train_propose"
TRAIN_WORLD = "train_world"
TRAIN_RAILMASK = "train_railmask"
TRAIN_ENSEMBLE = "train_ensemble"
TRAIN_START = "train_start"
TRAIN_STOP = "train_stop"
TRAIN_DISMISS = "train_dismiss"
TRAIN_USE = "train_use"
ADAPT_UPLOADS = "adapt_uploads"
ADAPT_UPLOADS_START = "adapt_uploads_start"
CALIBRATE_UPLOADS = "calibrate_uploads"
CALIBRATE_START = "calibrate_start"
CALIBRATE_USE = "calibrate_use"
CALIBRATED = "_calibrated_weights"
_ADAPT_JOB = "_adapt_job"
_ADAPTED = "_adapted_weights"


class TrainingBusy(RuntimeError):
    """Another adaptation is running on this server (one at a time: they share the cores)."""


def _adapt_lock() -> Path:
    return runs_root() / "adapt.lock"


def running_adaptation() -> int | None:
    """The pid of the adaptation running on this server (any session), or None.

    A lock file names the child's pid; a dead pid (or one reused by another program) is stale.
    """
    lock = _adapt_lock()
    try:
        pid = int(lock.read_text(encoding="utf-8").strip() or 0)
    except (OSError, ValueError):
        return None
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        cmdline = []
    if pid <= 0 or b"adapt" not in cmdline:
        lock.unlink(missing_ok=True)
        return None
    return pid


def start_adaptation(
    frames_dir: Path,
    name: str,
    *,
    base: str,
    steps: int,
    propose: bool,
    world: bool,
    railmask: bool = False,
    ensemble: tuple[str, ...] = (),
    far_bias: float = 0.0,
) -> BackgroundJob:
    """Start ``python -m core adapt`` writing ``NAME.safetensors`` among the user's weights.

    `ensemble` names further local weights adapted alongside `base` and averaged with it;
    `far_bias` is ``--far-bias`` (`core.adapt.AdaptSettings.far_bias`).

    Raises:
        TrainingBusy: another adaptation runs on this server.
        OSError: the child could not be started.
    """
    from core.io.weights import resolve_weights, user_weights_dir

    if running_adaptation() is not None:
        raise TrainingBusy("another adaptation is running on this server; wait for it to end")
    out_dir = runs_root() / f"adapt-{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    weights = user_weights_dir() / f"{name}.safetensors"
    progress = out_dir / "progress.jsonl"
    args = ["adapt", "--frames", str(frames_dir), "--out", str(weights)]
    args += ["--base", str(resolve_weights(base)), "--steps", str(int(steps))]
    args += ["--work-dir", str(out_dir / "work"), "--progress", str(progress), "--quiet"]
    args += ["--propose"] if propose else []
    args += [] if world else ["--no-world"]
    args += ["--railmask"] if railmask else []
    args += ["--far-bias", f"{float(far_bias):g}"] if far_bias else []
    for member in ensemble:
        args += ["--ensemble", str(resolve_weights(member))]
    job = start_job(
        "adapt",
        args,
        data_dir=frames_dir,
        report_path=weights,
        progress_path=progress,
        out_dir=out_dir,
        session_key=_ADAPT_JOB,
    )
    lock = _adapt_lock()
    lock.parent.mkdir(parents=True, exist_ok=True)
    lock.write_text(str(job.process.pid), encoding="utf-8")
    return job


def adaptation_job() -> BackgroundJob | None:
    return st.session_state.get(_ADAPT_JOB)


def end_adaptation_job() -> None:
    """Forget this session's adaptation and release the server's lock if it was ours."""
    job = st.session_state.pop(_ADAPT_JOB, None)
    lock = _adapt_lock()
    if job is not None and running_adaptation() in (None, job.process.pid):
        lock.unlink(missing_ok=True)


def adapted_weights() -> str | None:
    """The weights name the last finished adaptation of this session wrote, if any."""
    return st.session_state.get(_ADAPTED)


def set_adapted_weights(name: str) -> None:
    st.session_state[_ADAPTED] = name


def use_weights(name: str) -> None:
    """Select `name` in the sidebar's picker (takes effect on the next run)."""
    st.session_state[WEIGHTS] = name
