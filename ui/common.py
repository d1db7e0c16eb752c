"""Widgets several pages share: user errors, weights sidebar, picture and rail-mask inputs.

Pages call these in order (inputs -> one core call via `ui.cache` -> outputs). Every user error
from core (ImageError, ValueError, a missing file) is shown with `st.error` and stops only the
current page or fragment: the app never shows a traceback for bad input. Each page's own widgets
are in the module of the same name (`ui.detect`, `ui.teach`, `ui.evaluate`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import streamlit as st

from core.detect.pipeline import DEFAULT_PROPOSER
from ui import cache, state
from ui.cache import SAMPLES, Picture

# Uploads beyond this are refused before decoding: an 8K frame (33 MP) still passes, a panorama
# of several hundred megapixels would stall every session of the server.
MAX_UPLOAD_PIXELS = 40_000_000
MAX_UPLOAD_PIXELS_TEXT = "40 megapixels (e.g. 8192 x 4880)"
PHOTO_TYPES = ["png", "jpg", "jpeg", "webp", "bmp", "tif", "tiff"]  # batch uploads of photos


# ---------------------------------------------------------------------------------------------
# Errors


@contextmanager
def user_errors(what: str) -> Iterator[None]:
    """Turn core's input errors into an `st.error` and stop the page (or fragment) cleanly.

    Args:
        what: the start of the message, saying what failed ("Could not read the image").
    """
    from core.io.images import ImageError

    try:
        yield
    except ImportError as err:
        st.error(f"{what}: a part of RailSight is not installed yet ({err.name or err}).")
        st.stop()
    except (ImageError, ValueError, FileNotFoundError, KeyError, OSError) as err:
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        st.error(f"{what}: {message}")
        st.stop()


# ---------------------------------------------------------------------------------------------
# Weights (shared sidebar)


def _receptive_field(card: dict[str, Any]) -> int | None:
    value = card.get("receptive_field")
    return int(value) if value else None


def flatten_metrics(metrics: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Walk a card's nested ``metrics`` dict into ("dataset / name", value) rows.

    Values are the card's numbers and notes (strings, e.g. why a validation was skipped); nulls
    are left out.
    """
    rows: list[tuple[str, Any]] = []
    if isinstance(metrics, dict):
        for key, value in metrics.items():
            rows += flatten_metrics(value, f"{prefix} / {key}" if prefix else str(key))
    elif isinstance(metrics, (int, float, str)) and not isinstance(metrics, bool):
        rows.append((prefix, metrics))
    return rows


def _metric_text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4f}".rstrip("0").rstrip(".") if value != int(value) else f"{value:.0f}"
    return str(value)


def weights_card(name: str) -> None:
    """Show what weights `name` are, what they score and how they were trained."""
    from core.evaluate import describe_default

    try:
        card = cache.weight_card(name)
    except (FileNotFoundError, ValueError) as err:
        st.error(f"Cannot read the card of {name}: {err}")
        return
    k_p = _receptive_field(card)
    st.caption(card.get("description") or "Local detector (PatchClass) trained by RailSight.")
    localise = card.get("localise") or {}
    facts = {
        "receptive field K_p": f"{k_p} px" if k_p else "n/a",
        "default K / theta": f"{localise.get('density_kernel', '?')} / "
        f"{localise.get('threshold', '?')}",
        "default chosen as": describe_default(card),
        "parameters": f"{card.get('num_params', '?'):,}"
        if isinstance(card.get("num_params"), int)
        else "?",
        "model": card.get("model", "?"),
        "created": card.get("created", "?"),
    }
    st.markdown("\n".join(f"- **{key}**: {value}" for key, value in facts.items()))
    rows = flatten_metrics(card.get("metrics", {}))
    if rows:
        st.dataframe(
            [{"metric": path, "value": _metric_text(value)} for path, value in rows],
            hide_index=True,
            width="stretch",
        )
    else:
        st.caption("No measured metrics on this card yet.")
    with st.expander("Recipe and training config"):
        st.json({key: card.get(key) for key in ("recipe", "resolved_config", "data", "seed")})


def sidebar() -> str | None:
    """The shared sidebar: the weights picker with the chosen weights' card."""
    with st.sidebar:
        st.header("RailSight")
        try:
            names = cache.detector_weight_names()
        except ImportError as err:
            st.error(f"The weights module is not installed yet ({err.name}).")
            return None
        if not names:
            st.error(
                "No local-detector weights found in weights_recipes/. Train them with "
                "`python -m core train weights_recipes/local_rf21.toml`."
            )
            return None
        default = state.selected_weights(names)
        chosen = st.selectbox(
            "Detector weights",
            names,
            index=names.index(default) if default in names else 0,
            key=state.WEIGHTS,
            bind="query-params",
            help="local_rfNN: the local detector with receptive field K_p = NN px, the patch size "
            "the network sees around each pixel (13 to 51 px; the paper's best is 21). "
            "patchdiff_*: the global detector, comparing the image with an auto-encoder's "
            "obstacle-free reconstruction (the Compare page shows them side by side). "
            "ae_mse_error / ae_ssim_error: the paper's MSE AE and SSIM AE baselines, the plain "
            "per-pixel difference between image and reconstruction.",
        )
        weights_card(chosen)
    return chosen


def require_weights(*, local_only: bool = False) -> str:
    """The detector chosen in the sidebar; stops the page with a message when there is none.

    Args:
        local_only: pages about the local method (Teach, the Compare page's local map) get the
            chosen weights when they are local, else the default local ones.
    """
    with user_errors("Could not list the weights"):
        names = cache.local_weight_names() if local_only else cache.detector_weight_names()
    chosen = state.selected_weights(names)
    if chosen is None:
        st.error("No local-detector weights are installed, so nothing can be scored yet.")
        st.stop()
    return chosen


def localise_defaults(weights: str) -> tuple[int, float]:
    """K and theta from the weights' card (`localise` block), else the paper's PatchClass21 ones."""
    from core.detect.pipeline import FALLBACK_KERNEL, FALLBACK_THRESHOLD

    try:
        localise = cache.weight_card(weights).get("localise") or {}
    except (FileNotFoundError, ValueError):
        localise = {}
    kernel = int(localise.get("density_kernel", FALLBACK_KERNEL))
    threshold = float(localise.get("threshold", FALLBACK_THRESHOLD))
    return kernel | 1, min(max(threshold, 0.0), 0.99)


# ---------------------------------------------------------------------------------------------
# Image input


def _check_upload_size(data: bytes) -> None:
    from PIL import Image, UnidentifiedImageError

    from core.io.images import ImageError

    try:
        import io

        width, height = Image.open(io.BytesIO(data)).size  # reads the header only
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return  # read_image gives the precise message for unreadable files
    if width * height > MAX_UPLOAD_PIXELS:
        raise ImageError(
            f"the image is {width}x{height} ({width * height / 1e6:.0f} megapixels); "
            f"the app accepts up to {MAX_UPLOAD_PIXELS_TEXT}: crop or downscale it first"
        )


_IMAGE_SOURCES = {
    "reprojected": "From the Reproject page",
    "sample": "Sample from the embedded world",
    "upload": "Upload",
}


def picture_input(
    page: str,
    *,
    bind_sample: bool = False,
    offer_reprojected: bool = False,
    frames_only: bool = False,
) -> Picture | None:
    """Pick a sample from the embedded world or upload an image.

    Args:
        page: prefix that keeps this page's widgets apart from other pages'.
        bind_sample: put the chosen sample into the URL (``?sample=...``).
        offer_reprojected: also offer, first, the image handed over by the Reproject page's
            "Use in Detect" (when it had one).
        frames_only: offer only the full-frame samples (no 224 px crops).

    Returns:
        The picture, or None (nothing uploaded yet, or a bad upload, already reported).
    """
    reprojected = state.reprojected_for_detect() if offer_reprojected else None
    if reprojected is not None and reprojected.image is None:
        reprojected = None
    options = ["sample", "upload"] if reprojected is None else list(_IMAGE_SOURCES)
    source = st.radio(
        "Image",
        options,
        format_func=_IMAGE_SOURCES.get,
        horizontal=True,
        # A new key when the options change, so a hand-over shows up selected.
        key=f"{page}_{state.IMAGE_SOURCE}" + ("" if reprojected is None else "_reprojected"),
    )
    if source == "reprojected":
        key = reprojected.image_key or f"reprojected-{reprojected.mask_key}"
        return Picture(reprojected.name or "reprojected.png", key, reprojected.image)
    if source == "sample":
        # No format_func: a bound selectbox writes the shown text into the URL.
        sample_id = st.selectbox(
            "Sample",
            [key for key, spec in SAMPLES.items() if not (frames_only and spec.is_crop)],
            key=state.SAMPLE if bind_sample else f"{page}_{state.SAMPLE}",
            bind="query-params" if bind_sample else None,
        )
        st.caption(f"{SAMPLES[sample_id].label}, rendered by the embedded railway world.")
        with user_errors("Could not generate the sample"):
            return cache.sample(sample_id)
    uploaded = st.file_uploader(
        "PNG or JPEG of any size: large frames (1920x1080 and up) are scored crop by crop "
        "along the track",
        type=["png", "jpg", "jpeg"],
        key=f"{page}_{state.UPLOAD}",
    )
    if uploaded is None:
        st.info("Upload an image to start, or switch to a sample.")
        return None
    from core.io.images import ImageError

    data = uploaded.getvalue()
    try:
        _check_upload_size(data)
        return cache.decode_image(data, uploaded.name)
    except ImageError as err:
        st.error(f"Could not use {uploaded.name}: {err}")
        return None


# ---------------------------------------------------------------------------------------------
# Rail mask: source, correction, checks

_MASK_SOURCES = {
    "reprojected": "Reprojected (from the Reproject page)",
    "exact": "Exact (from the world)",
    "proposed": "Proposed by the rail-mask network",
    "upload": "Upload a mask",
    "draw": "Draw it from scratch",
}


def rail_mask_input(picture: Picture, weights: str | None = None) -> state.EditedMask | None:
    """Choose where the rail mask E comes from; returns the mask under correction.

    Args:
        picture: the image the mask is for.
        weights: the page's detector. "Proposed" is the mask `core detect` would look in with
            it: an adapted detector's own proposer where its card names one, else the shipped one.

    Returns:
        The session's `EditedMask` for this image and source, or None (reported already).
    """
    options = [
        key
        for key in _MASK_SOURCES
        if key != "reprojected" and (key != "exact" or picture.exact_mask is not None)
    ]
    height, width = picture.image.shape[:2]
    reprojected = state.reprojected_for_detect()
    if reprojected is not None and reprojected.mask.shape != (height, width):
        mask_h, mask_w = reprojected.mask.shape
        st.caption(
            f"The reprojected mask ({mask_w}x{mask_h}) does not fit this {width}x{height} image: "
            "pick the image 'From the Reproject page' to use it."
        )
        reprojected = None
    if reprojected is not None:
        options.insert(0, "reprojected")  # first, so a hand-over shows up selected
    source = st.radio(
        "Rail mask E (where the track is: only pixels inside it can be obstacles)",
        options,
        format_func=_MASK_SOURCES.get,
        horizontal=True,
        key=f"{state.MASK_SOURCE}_{len(options)}" + ("r" if reprojected is not None else ""),
    )
    if source == "reprojected":
        base = (reprojected.mask > 0).astype(np.uint8)
        return state.edited_mask(f"{picture.key}|reprojected|{reprojected.mask_key}", base)
    if source == "exact":
        return state.edited_mask(f"{picture.key}|exact", picture.exact_mask)
    if source == "draw":
        empty = np.zeros((height, width), dtype=np.uint8)
        return state.edited_mask(f"{picture.key}|draw", empty)
    if source == "proposed":
        proposer = cache.detector_proposer(weights)
        if proposer != DEFAULT_PROPOSER:
            st.caption(f"Proposed by the rail-mask network adapted with {weights}: {proposer}")
        try:
            proposal = cache.propose_mask(picture.image, proposer)
        except ImportError as err:
            st.error(f"The rail-mask proposer is not installed yet ({err.name}).")
            return None
        except (ValueError, FileNotFoundError, KeyError, OSError) as err:
            st.error(f"Could not propose a rail mask: {err}. Upload or draw one instead.")
            return None
        return state.edited_mask(f"{picture.key}|proposed|{proposer}", proposal)
    uploaded = st.file_uploader(
        f"Rail mask PNG, exactly {width}x{height}, rail = white (or 1), elsewhere black (0)",
        type=["png"],
        key=state.MASK_UPLOAD,
    )
    if uploaded is None:
        st.info("Upload a mask of the same size as the image.")
        return None
    from core.io.images import ImageError

    try:
        mask = cache.decode_mask(uploaded.getvalue(), (height, width))
    except ImageError as err:
        st.error(f"Could not use the mask {uploaded.name}: {err}")
        return None
    return state.edited_mask(f"{picture.key}|upload|{uploaded.file_id}", mask)


def mask_is_usable(mask: np.ndarray) -> bool:
    """Report an empty rail mask (nothing to score); True when the mask has rail pixels."""
    if not mask.any():
        st.error(
            "The rail mask is empty, so there is no track to search. Paint the track with the "
            "green brush and press 'Apply correction', or choose another mask source."
        )
        return False
    return True


_TOOLS = {
    "Brush: add rail": ("freedraw", "add"),
    "Brush: erase": ("freedraw", "erase"),
    "Polygon: add": ("polygon", "add"),
    "Polygon: subtract": ("polygon", "erase"),
}


@st.fragment
def mask_editor(picture: Picture, edited: state.EditedMask) -> None:
    """Draw corrections over the rail mask; 'Apply' commits them (undoable) and reruns the page.

    A fragment, so painting reruns only the editor, not the detector. Green adds rail, magenta
    erases it (the canvas has no eraser, see `core.mask_edit`); polygons close on their first
    vertex.
    """
    from PIL import Image
    from streamlit_drawable_canvas import st_canvas

    from core import mask_edit

    tools, canvas_col = st.columns([1, 3])
    with tools:
        tool = st.radio("Tool", list(_TOOLS), key=state.MASK_TOOL)
        brush = st.slider("Brush size (canvas px)", 2, 80, 24, key=state.BRUSH_SIZE)
        st.caption(
            "Green strokes add rail, magenta strokes erase it. Polygon: click the corners, then "
            "click the first corner to close it. 'Apply correction' bakes the strokes into the "
            "mask and reruns the detector."
        )
    mode, action = _TOOLS[tool]
    colour = mask_edit.css_colour(
        mask_edit.ADD_COLOUR if action == "add" else mask_edit.ERASE_COLOUR
    )
    height, width = picture.image.shape[:2]
    size = mask_edit.canvas_size((height, width))
    with user_errors("Could not draw the mask"):
        background = cache.mask_canvas_background(picture.image, edited.mask, size, 0.45)
    with canvas_col:
        result = st_canvas(
            fill_color=colour,
            stroke_width=brush if mode == "freedraw" else 2,
            stroke_color=colour,
            background_image=Image.fromarray(background),
            update_streamlit=True,
            width=size[0],
            height=size[1],
            drawing_mode=mode,
            return_image_data=True,
            key=state.canvas_key(),
        )
    strokes = result.image_data
    fit = mask_edit.CanvasFit.from_component(result.background_fit, size, (height, width))
    painted = strokes is not None and bool(mask_edit.classify_strokes(strokes).any())
    if painted:
        st.caption("Strokes drawn, not applied yet: press 'Apply correction' to use them.")
    apply_col, discard_col, undo_col, reset_col, save_col = st.columns(5)
    if apply_col.button("Apply correction", type="primary", key=state.MASK_APPLY):
        if not painted:
            st.info("Nothing painted yet: draw on the image first.")
        else:
            edited.commit(mask_edit.merge_canvas(edited.mask, strokes, fit))
            state.next_canvas()
            st.rerun()
    if discard_col.button("Discard strokes", key=state.MASK_DISCARD):
        state.next_canvas()
        st.rerun()  # scope="fragment" is illegal when this runs as part of a full rerun
    if undo_col.button(
        "Undo last correction", disabled=not edited.history.can_undo, key=state.MASK_UNDO
    ):
        edited.undo()
        state.next_canvas()
        st.rerun()
    if reset_col.button("Reset to source mask", key=state.MASK_RESET):
        edited.reset()
        state.next_canvas()
        st.rerun()
    save_col.download_button(
        "Download mask PNG",
        cache.mask_png(edited.mask),
        file_name=f"{Path(picture.name).stem}_mask.png",
        mime="image/png",
        on_click="ignore",
    )


# ---------------------------------------------------------------------------------------------
# Shared by several pages


def pipeline_panels(steps: list) -> None:
    """The pipeline panels in a row, each with its one-line explanation."""
    for column, step in zip(st.columns(len(steps)), steps, strict=True):
        with column:
            st.image(step.image, caption=step.title, width="stretch")
            st.caption(step.explanation)


def data_root() -> Path:
    """Root of all datasets the app may read (``RAILSIGHT_DATA_ROOT``, default ``./data``)."""
    return Path(os.environ.get("RAILSIGHT_DATA_ROOT", "data")).resolve()


def job_failure(job: state.BackgroundJob, *, dismiss_key: str, forget: Callable[[], None]) -> None:
    """A failed background job: its command, exit code and the end of its log, and Dismiss.

    Args:
        job: the finished job (non-zero exit code).
        dismiss_key: the Dismiss button's key.
        forget: what Dismiss does (drop the job from the session).
    """
    command = " ".join(a for a in job.args[:2] if not a.startswith("-"))
    st.error(
        f"`python -m core {command}` failed (exit {job.process.returncode}):"
        f"\n\n```\n{job.log_tail()}\n```"
    )
    if st.button("Dismiss", key=dismiss_key):
        forget()
        st.rerun()


def folder_under_root(typed: str) -> Path | None:
    """The folder `typed` names under the data root, or None after saying why not.

    Refuses paths that leave the root (``..``, absolute paths, symlinks; `resolve_under`).
    """
    from core.io.images import ImageError, resolve_under

    root = data_root()
    try:
        folder = resolve_under(root, typed)
    except ImageError as err:
        st.error(str(err))
        return None
    if not folder.is_dir():
        st.error(f"{typed}: no such folder under {root}.")
        return None
    return folder
