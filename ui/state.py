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

# App-owned values (not widgets).
_EDITED_MASK = "_edited_mask"
_CANVAS_REVISION = "_canvas_revision"
_JOB = "_background_job"
_PENDING_DATASET = "_pending_dataset"
_EVAL_REPORT = "_eval_report"
_CANVAS_PREFIX = "mask_canvas_"

DEFAULT_WEIGHTS = "local_rf21"
REPO_ROOT = Path(__file__).resolve().parents[1]


def init() -> None:
    """Create the app-owned keys once per session (widgets create their own)."""
    st.session_state.setdefault(_CANVAS_REVISION, 0)


def selected_weights(available: list[str]) -> str | None:
    """The weights chosen in the sidebar, or the paper's default K_p = 21 when none was chosen yet.

    Pages run alone in tests (no sidebar), hence the fallback.
    """
    chosen = st.session_state.get(WEIGHTS)
    if chosen in available:
        return chosen
    if DEFAULT_WEIGHTS in available:
        return DEFAULT_WEIGHTS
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
) -> BackgroundJob:
    """Start ``python -m core ARGS`` in the background and remember it for this session.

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
    st.session_state[_JOB] = job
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
