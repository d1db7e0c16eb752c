"""Widget groups of the app: each draws its widgets and returns the values the page needs.

Pages call these in order (inputs -> one core call via `ui.cache` -> outputs). Every user error
from core (ImageError, ValueError, a missing file) is shown with `st.error` and stops only the
current page or fragment: the app never shows a traceback for bad input.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import streamlit as st

from ui import cache, state
from ui.cache import SAMPLES, Picture

# Uploads beyond this are refused before decoding: an 8K frame (33 MP) still passes, a panorama
# of several hundred megapixels would stall every session of the server.
MAX_UPLOAD_PIXELS = 40_000_000
MAX_UPLOAD_PIXELS_TEXT = "40 megapixels (e.g. 8192 x 4880)"
# Paper, Table I/II (FishyRails, local method, K_p = 21): quoted, not measured here.
PAPER_RESULTS = {
    "RailSight paper, local (K_p = 21)": {"f1": 0.863, "auroc": 0.926},
    "DeepLabV3 baseline (paper)": {"f1": 0.535, "auroc": 0.817},
}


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


def headline_metrics(card: dict[str, Any]) -> dict[str, float | str]:
    """The F1 and AUROC a card reports, preferring FishyRails-like test sets.

    Returns:
        ``{"f1": ..., "auroc": ..., "where": "dataset / split"}`` with whatever was found.
    """
    rows = flatten_metrics(card.get("metrics", {}))

    def rank(path: str) -> tuple[int, int]:
        lowered = path.lower()
        return (0 if "fishy" in lowered else 1, 0 if "test" in lowered else 1)

    found: dict[str, float | str] = {}
    for wanted, names in (("f1", ("f1_best", "f1")), ("auroc", ("auroc", "pixel_auroc"))):
        matches = [
            (path, v)
            for path, v in rows
            if path.rsplit(" / ", 1)[-1] in names and isinstance(v, (int, float))
        ]
        if matches:
            path, value = min(matches, key=lambda item: rank(item[0]))
            found[wanted] = value
            found.setdefault("where", path.rsplit(" / ", 1)[0] if " / " in path else "")
    return found


def weights_card(name: str) -> None:
    """Show what weights `name` are, what they score and how they were trained."""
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
            names = cache.local_weight_names()
        except ImportError as err:
            st.error(f"The weights module is not installed yet ({err.name}).")
            return None
        if not names:
            st.error(
                "No local-detector weights found in weights_recipes/. Train them with "
                "`python -m core reproduce weights_recipes/local_rf21.toml`."
            )
            return None
        default = state.selected_weights(names)
        chosen = st.selectbox(
            "Local detector weights",
            names,
            index=names.index(default) if default in names else 0,
            key=state.WEIGHTS,
            bind="query-params",
            help="local_rfNN has receptive field K_p = NN px: the patch size the network sees "
            "around each pixel (13 to 51 px; the paper's best is 21).",
        )
        weights_card(chosen)
    return chosen


def require_weights() -> str:
    """The selected local weights; stops the page with a message when there are none."""
    with user_errors("Could not list the weights"):
        names = cache.local_weight_names()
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


def picture_input(page: str, *, bind_sample: bool = False) -> Picture | None:
    """Pick a sample from the embedded world or upload an image.

    Args:
        page: prefix that keeps this page's widgets apart from other pages'.
        bind_sample: put the chosen sample into the URL (``?sample=...``).

    Returns:
        The picture, or None (nothing uploaded yet, or a bad upload, already reported).
    """
    source = st.radio(
        "Image",
        ["sample", "upload"],
        format_func={"sample": "Sample from the embedded world", "upload": "Upload"}.get,
        horizontal=True,
        key=f"{page}_{state.IMAGE_SOURCE}",
    )
    if source == "sample":
        # No format_func: a bound selectbox writes the shown text into the URL.
        sample_id = st.selectbox(
            "Sample",
            list(SAMPLES),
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
    "exact": "Exact (from the world)",
    "proposed": "Proposed by the rail-mask network",
    "upload": "Upload a mask",
    "draw": "Draw it from scratch",
}


def rail_mask_input(picture: Picture) -> state.EditedMask | None:
    """Choose where the rail mask E comes from; returns the mask under correction.

    Returns:
        The session's `EditedMask` for this image and source, or None (reported already).
    """
    options = [key for key in _MASK_SOURCES if key != "exact" or picture.exact_mask is not None]
    source = st.radio(
        "Rail mask E (where the track is: only pixels inside it can be obstacles)",
        options,
        format_func=_MASK_SOURCES.get,
        horizontal=True,
        key=f"{state.MASK_SOURCE}_{len(options)}",
    )
    height, width = picture.image.shape[:2]
    if source == "exact":
        return state.edited_mask(f"{picture.key}|exact", picture.exact_mask)
    if source == "draw":
        empty = np.zeros((height, width), dtype=np.uint8)
        return state.edited_mask(f"{picture.key}|draw", empty)
    if source == "proposed":
        try:
            proposal = cache.propose_mask(picture.image)
        except ImportError as err:
            st.error(f"The rail-mask proposer is not installed yet ({err.name}).")
            return None
        except (ValueError, FileNotFoundError, KeyError, OSError) as err:
            st.error(f"Could not propose a rail mask: {err}. Upload or draw one instead.")
            return None
        return state.edited_mask(f"{picture.key}|proposed", proposal)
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
# Detection


def localise_controls(weights: str) -> tuple[int, float, float]:
    """K, theta and the overlay opacity, bound to the URL; defaults from the weights' card."""
    default_kernel, default_threshold = localise_defaults(weights)
    k_col, theta_col, opacity_col = st.columns(3)
    kernel = k_col.slider(
        "K: density kernel (px)",
        1,
        75,
        min(default_kernel, 75),
        step=2,
        key=state.DENSITY_KERNEL,
        bind="query-params",
        help="Side of the box filter that averages the anomaly map into the density rho.",
    )
    threshold = theta_col.slider(
        "theta: density threshold",
        0.0,
        0.99,
        default_threshold,
        step=0.01,
        key=state.THRESHOLD,
        bind="query-params",
        help="An obstacle is reported where the density is strictly above theta.",
    )
    opacity = opacity_col.slider(
        "Overlay opacity", 0.0, 1.0, 0.5, step=0.05, key=state.OPACITY, bind="query-params"
    )
    return int(kernel) | 1, float(threshold), float(opacity)


def score_picture(weights: str, picture: Picture, rail_mask: np.ndarray) -> None:
    """Score the image once (cached); large frames show a progress bar while their crops run."""
    with user_errors("Could not score the image"):
        cache.score(weights, picture.image, rail_mask)


@st.fragment
def detection_results(weights: str, picture: Picture, rail_mask: np.ndarray) -> None:
    """Live K / theta / opacity sliders and every output that depends on them.

    A fragment: moving a slider re-runs only localisation on the cached anomaly map.
    """
    kernel, threshold, opacity = localise_controls(weights)
    with user_errors("Could not localise obstacles"):
        views = cache.detection_views(weights, picture.image, rail_mask, kernel, threshold, opacity)
    found = views.localisation
    overlay_col, table_col = st.columns([3, 2])
    with overlay_col, st.container(key=state.DETECTION_OVERLAY):
        st.image(
            views.overlay,
            caption=f"Detections (K = {kernel}, theta = {threshold:.2f}): tinted density above "
            "theta, a box and a cross at the centroid of each region",
            width="stretch",
        )
    with table_col:
        verdict = f"{len(found.regions)} found" if found.found else "none found"
        st.metric("Obstacles", verdict, help="Regions where the density rho exceeds theta.")
        st.metric("Peak density", f"{found.max_density:.3f}", help=f"theta = {threshold:.2f}")
        if views.regions:
            st.dataframe(views.regions, hide_index=True, width="stretch")
        else:
            st.info("No region of the density is above theta. Lower theta to see weaker ones.")
        detection_downloads(weights, picture, rail_mask, views, opacity)
    st.subheader("Step by step (as in the paper's Figure 3)")
    pipeline_panels(views.steps)


def detection_downloads(
    weights: str,
    picture: Picture,
    rail_mask: np.ndarray,
    views: cache.DetectionViews,
    opacity: float,
) -> None:
    """Download buttons; the big files are made only when clicked (Streamlit runs the callable)."""
    import io

    from core import viz
    from core.io.images import encode_png

    scored = cache.score(weights, picture.image, rail_mask)

    def overlay_png() -> bytes:
        return encode_png(viz.detection_overlay(picture.image, views.localisation, opacity))

    def anomaly_png() -> bytes:
        visual = viz.anomaly_visual(scored.anomaly_map, scored.rail_mask, scored.coverage)
        return encode_png(visual)

    def anomaly_npy() -> bytes:
        buffer = io.BytesIO()
        np.save(buffer, scored.anomaly_map, allow_pickle=False)
        return buffer.getvalue()

    stem = Path(picture.name).stem
    for label, data, suffix, mime in (
        ("Overlay PNG", overlay_png, "_detections.png", "image/png"),
        ("Anomaly map PNG", anomaly_png, "_anomaly.png", "image/png"),
        ("Anomaly map .npy", anomaly_npy, "_anomaly.npy", "application/octet-stream"),
        ("Detections JSON", views.detections_json, "_detections.json", "application/json"),
    ):
        st.download_button(
            label, data, file_name=stem + suffix, mime=mime, on_click="ignore", width="stretch"
        )


def pipeline_panels(steps: list) -> None:
    """The pipeline panels in a row, each with its one-line explanation."""
    for column, step in zip(st.columns(len(steps)), steps, strict=True):
        with column:
            st.image(step.image, caption=step.title, width="stretch")
            st.caption(step.explanation)


# ---------------------------------------------------------------------------------------------
# Teach


def teach_rail_mask(picture: Picture) -> np.ndarray | None:
    """The world's exact mask for samples, the proposer's for uploads (None: reported)."""
    if picture.exact_mask is not None:
        return picture.exact_mask
    with user_errors("Could not propose a rail mask for this image"):
        mask = cache.propose_mask(picture.image)
    return mask if mask_is_usable(mask) else None


def receptive_fields(names: list[str]) -> dict[int, str]:
    """K_p -> weights name for every installed local detector."""
    found = {}
    for name in names:
        k_p = _receptive_field(cache.weight_card(name))
        if k_p:
            found.setdefault(k_p, name)
    return dict(sorted(found.items()))


def patch_explorer(picture: Picture, fields: dict[int, str]) -> None:
    """Click a pixel; see the K_p x K_p patch each network sees there, as squares and zoomed."""
    from streamlit_image_coordinates import streamlit_image_coordinates

    from core.teach import click_to_pixel

    height, width = picture.image.shape[:2]
    click = st.session_state.get(state.TEACH_CLICK)
    if click:
        xy = click_to_pixel(click, (height, width))
    elif picture.obstacle_box is not None:
        # Start on the obstacle: the patch there is the one that does not look like railway.
        left, top, right, bottom = picture.obstacle_box
        xy = ((left + right) // 2, (top + bottom) // 2)
    else:
        xy = (width // 2, height * 2 // 3)
    marked, sheet = cache.receptive_field_view(picture.image, xy, tuple(fields))
    left, right = st.columns([3, 2])
    with left:
        streamlit_image_coordinates(
            marked, key=state.TEACH_CLICK, width=max(448, min(720, marked.shape[1]))
        )
        st.caption(f"Pixel (x, y) = {xy}. Click anywhere on the image to move it.")
    with right:
        st.markdown("**What each network sees at this pixel**, all enlarged by one factor:")
        st.image(sheet)
        st.caption(
            "The frame colours match the squares on the image. Only this patch decides whether "
            "the pixel looks like railway."
        )


def maps_side_by_side(picture: Picture, rail_mask: np.ndarray, fields: dict[int, str]) -> None:
    """The anomaly maps of every installed K_p on one image."""
    with user_errors("Could not score with every receptive field"):
        sheet = cache.maps_by_receptive_field(tuple(fields.values()), picture.image, rail_mask)
    st.image(sheet, width="stretch")
    st.caption(
        "Black = railway, white = anomaly ('not railway'), grey = outside the rail mask "
        "(ignored). A small K_p sees too little to be sure; a large one starts to read context."
    )


def pipeline_walkthrough(weights: str, picture: Picture, rail_mask: np.ndarray) -> None:
    """The localisation pipeline for the chosen weights, with its own K and theta sliders."""
    default_kernel, default_threshold = localise_defaults(weights)
    k_col, theta_col = st.columns(2)
    kernel = k_col.slider(
        "K: density kernel (px)", 1, 75, default_kernel, step=2, key=state.TEACH_KERNEL
    )
    threshold = theta_col.slider(
        "theta: threshold", 0.0, 0.99, default_threshold, step=0.01, key=state.TEACH_THRESHOLD
    )
    with user_errors("Could not run the pipeline"):
        steps = cache.teach_steps(weights, picture.image, rail_mask, int(kernel) | 1, threshold)
    pipeline_panels(steps)


METHOD_TEXT = """
**How RailSight finds obstacles without knowing what an obstacle is.**
A small fully convolutional network labels every pixel as *railway* or *not railway*. It is
deliberately shallow: each decision depends only on the K_p x K_p patch around the pixel (its
receptive field, 13 to 51 px). Rails, sleepers and ballast look the same in any small patch, so
the network learns them well from obstacle-free track and from random non-railway photos used as
negatives. It never sees obstacles in training. A person, a box or a fallen tree on the track
simply does not look like railway in a small patch, while a deep network with a large receptive
field would tend to "complete" the track from context and miss it.

**From pixels to a detection.** We know where the track is (the rail mask E: from a map and the
train's pose, here from the world, the proposer or your drawing). Inside E, the anomaly map s is
the network's "not railway" score. A K x K mean filter turns s into a density rho that ignores
isolated stray pixels, a threshold theta keeps only rho > theta, and the centroid of what remains
is the obstacle's position. The image reports an obstacle when the largest density exceeds theta.

The paper also tries adding global information (an autoencoder that paints an obstacle-free
version of the image, compared with the original by a second local network); this app shows the
purely local method, which had the best F1 in the paper (the global variants reach a slightly
higher AUROC).
"""


def method_comparison(names: list[str]) -> None:
    """The paper's FishyRails numbers next to those measured for RailSight's weights (cards)."""
    st.markdown(METHOD_TEXT)
    rows = [
        {"method": method, "source": "paper (FishyRails)", "F1": v["f1"], "AUROC": v["auroc"]}
        for method, v in PAPER_RESULTS.items()
    ]
    for name in names:
        card = cache.weight_card(name)
        found = headline_metrics(card)
        rows.append(
            {
                "method": f"RailSight {name} (K_p = {_receptive_field(card)})",
                "source": f"measured: {found.get('where') or 'no metrics on the card yet'}",
                "F1": found.get("f1"),
                "AUROC": found.get("auroc"),
            }
        )
    st.dataframe(rows, hide_index=True, width="stretch")
    st.caption(
        "Paper numbers are quoted from the publication (FishyRails: RailSem19 with pasted "
        "PascalVOC objects). RailSight's are read from each weights card, measured on the data "
        "named in the 'source' column, which is not the paper's test set."
    )


# ---------------------------------------------------------------------------------------------
# Evaluate


def data_root() -> Path:
    """Root of all datasets the app may read (``RAILSIGHT_DATA_ROOT``, default ``./data``)."""
    return Path(os.environ.get("RAILSIGHT_DATA_ROOT", "data")).resolve()


def _folder_datasets(root: Path) -> list[str]:
    """Folders under `root` (two levels) holding folder-format samples (``*_mask.png``)."""
    if not root.is_dir():
        return []
    found = []
    for folder in sorted([root, *root.glob("*"), *root.glob("*/*")]):
        if folder.is_dir() and next(folder.glob("*_mask.png"), None) is not None:
            found.append("." if folder == root else folder.relative_to(root).as_posix())
    return found


def dataset_picker() -> Path | None:
    """Choose a folder-format dataset under the data root; refuses paths outside it."""
    from core.io.images import ImageError, resolve_under

    root = data_root()
    pending = state.take_pending_dataset()
    if pending is not None:
        st.session_state[state.EVAL_DATASET] = pending
    typed = st.text_input(
        f"Dataset folder, relative to the data root {root}",
        key=state.EVAL_DATASET,
        placeholder="e.g. world-fishy-0",
    )
    known = _folder_datasets(root)
    if known:
        st.caption("Found under the data root: " + ", ".join(f"`{k}`" for k in known))
    if not typed:
        st.info("Type a dataset folder, or generate one from the embedded world below.")
        return None
    try:
        folder = resolve_under(root, typed)
    except ImageError as err:
        st.error(str(err))
        return None
    if not folder.is_dir():
        st.error(f"{typed}: no such folder under {root}.")
        return None
    if next(folder.glob("*_mask.png"), None) is None:
        st.error(f"{typed}: not a folder-format dataset (no NAME_mask.png files).")
        return None
    return folder


def dataset_generator() -> None:
    """Generate a FishyRails-style folder from the embedded world in a background process."""
    from core.io.images import ImageError, resolve_under

    with st.expander("Generate a dataset from the embedded world"):
        count_col, seed_col = st.columns(2)
        count = count_col.number_input(
            "Obstacle crops", 4, 2000, 40, step=4, key=state.EVAL_GENERATE_COUNT
        )
        seed = seed_col.number_input("Seed", 0, 10_000, 0, key=state.EVAL_GENERATE_SEED)
        name = f"world-fishy-{int(seed)}-{int(count)}"
        st.caption(f"Writes `{name}` under the data root (obstacle crops and their clean twins).")
        busy = state.background_job() is not None
        if st.button("Generate", disabled=busy, key=state.EVAL_GENERATE):
            try:
                out_dir = resolve_under(data_root(), name)
            except ImageError as err:
                st.error(str(err))
                return
            state.start_job(
                "generate",
                ["data", "fishy", "--out", str(out_dir), "--n", str(int(count))]
                + ["--seed", str(int(seed))],
                data_dir=out_dir,
            )
            st.rerun()


def evaluation_starter(weights: str, data_dir: Path | None) -> None:
    """The button that starts ``python -m core evaluate`` in the background."""
    busy = state.background_job() is not None
    if st.button(
        f"Evaluate {weights}", type="primary", disabled=busy or data_dir is None, key=state.EVAL_RUN
    ):
        state.start_evaluation(weights, data_dir)
        st.rerun()


def _progress(path: Path) -> tuple[int, int]:
    try:
        lines = path.read_text(encoding="utf-8").strip().splitlines()
        last = json.loads(lines[-1]) if lines else {}
    except (OSError, ValueError):
        last = {}
    return int(last.get("done", 0)), int(last.get("total", 0))


def job_monitor() -> None:
    """Show the background job, if any, polled once a second while the page stays usable."""
    if state.background_job() is not None:
        _job_monitor()


@st.fragment(run_every=1.0)
def _job_monitor() -> None:
    # Registered only while a job exists: when it ends, the full rerun below drops the timer.
    job = state.background_job()
    if job is None:
        return
    if not job.finished:
        done, total = _progress(job.progress_path) if job.progress_path else (0, 0)
        label = "Evaluating" if job.kind == "evaluate" else "Generating the dataset"
        text = f"{label}: {done} of {total} images" if total else f"{label}..."
        st.progress(done / total if total else 0.0, text=text)
        if st.button("Stop", key=state.JOB_STOP):
            job.process.terminate()
        return
    if job.process.returncode != 0:
        st.error(
            f"`python -m core {' '.join(job.args[:2])}` failed (exit {job.process.returncode}):"
            f"\n\n```\n{job.log_tail()}\n```"
        )
        if st.button("Dismiss", key=state.JOB_DISMISS):
            state.clear_background_job()
            st.rerun()
        return
    state.clear_background_job()
    if job.kind == "evaluate":
        try:
            report = json.loads(job.report_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            st.error(f"The evaluation finished but its report is unreadable: {err}")
            return
        state.set_evaluation_report(report, job.data_dir)
    else:
        state.set_pending_dataset(job.data_dir.relative_to(data_root()).as_posix())
    st.rerun()


def earlier_reports() -> None:
    """Open a report written by an earlier evaluation (``runs/eval-*/report.json``)."""
    reports = sorted(state.runs_root().glob("eval-*/report.json"), reverse=True)[:20]
    if not reports:
        return
    with st.expander("Open an earlier evaluation"):
        choice = st.selectbox(
            "Report", reports, format_func=lambda p: p.parent.name, key=state.EVAL_EARLIER
        )
        if st.button("Open", key=state.EVAL_OPEN):
            try:
                report = json.loads(choice.read_text(encoding="utf-8"))
            except (OSError, ValueError) as err:
                st.error(f"Unreadable report {choice}: {err}")
                return
            from core.io.images import ImageError, resolve_under

            try:  # the report names its data set; images are only shown from under the data root
                data_dir = resolve_under(data_root(), str(report.get("data", "")))
            except ImageError as err:
                st.error(f"This report's data set cannot be shown: {err}")
                return
            state.set_evaluation_report(report, data_dir)
            st.rerun()


def _as_float(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, (int, float)) else "n/a"


def evaluation_results() -> None:
    """Metrics, ROC curve, F1 over K x theta and the worst misses of the last report."""
    import plotly.express as px
    import plotly.graph_objects as go

    shown = state.evaluation_report()
    if shown is None:
        return
    report, data_dir = shown
    weights = Path(str(report.get("weights", "?"))).stem
    st.subheader(f"Results: {weights} on {data_dir.name}")
    columns = st.columns(6)
    for column, (label, value) in zip(
        columns,
        (
            ("Pixel AUROC", _as_float(report.get("auroc"))),
            ("AP", _as_float(report.get("ap"))),
            ("FPR at 95% TPR", _as_float(report.get("fpr95"))),
            ("Best F1", _as_float(report.get("f1_best"))),
            ("F1 at default", _as_float(report.get("f1_default"))),
            ("Images (with obstacle)", f"{report.get('n', '?')} ({report.get('n_pos', '?')})"),
        ),
        strict=True,
    ):
        column.metric(label, value)
    st.caption(
        f"Best F1 at K = {report.get('k_best')}, theta = {report.get('theta_best')}; "
        f"default setting K = {report.get('k')}, theta = {report.get('theta')}."
    )
    roc_col, grid_col = st.columns(2)
    roc = report.get("roc") or {}
    if roc.get("fpr"):
        figure = go.Figure(go.Scatter(x=roc["fpr"], y=roc["tpr"], mode="lines", name="ROC"))
        figure.add_trace(
            go.Scatter(x=[0, 1], y=[0, 1], mode="lines", line={"dash": "dot"}, name="chance")
        )
        figure.update_layout(
            title="Pixel ROC inside the rail mask",
            xaxis_title="false-positive rate",
            yaxis_title="true-positive rate",
            height=420,
        )
        roc_col.plotly_chart(figure, width="stretch")
    grid = report.get("f1_grid") or {}
    if grid.get("f1"):
        heat = px.imshow(
            grid["f1"],
            x=[f"{t:.2f}" for t in grid["thresholds"]],
            y=[str(k) for k in grid["kernels"]],
            zmin=0.0,
            zmax=1.0,
            color_continuous_scale="Viridis",
            labels={"x": "theta", "y": "K", "color": "F1"},
            aspect="auto",
            title="Image-level F1 over K x theta",
        )
        # Categorical axes: the K grid (7, 11, 15, ...) is not evenly spaced.
        heat.update_layout(height=420, xaxis_type="category", yaxis_type="category")
        grid_col.plotly_chart(heat, width="stretch")
    obstacles_found(report)
    worst_misses(report, data_dir)


def obstacles_found(report: dict[str, Any]) -> None:
    """Which obstacle kinds the default setting finds (FishyRails sets with an index.json)."""
    categories = (report.get("by_obstacle") or {}).get("category") or {}
    if not categories:
        return
    st.subheader("Obstacles found at the default setting, by kind")
    rows = sorted(  # the most often missed kinds first
        (
            {"obstacle": k, "found": c["found"], "of": c["n"], "rate": c["found"] / max(c["n"], 1)}
            for k, c in categories.items()
        ),
        key=lambda row: row["rate"],
    )
    st.dataframe(
        rows,
        hide_index=True,
        width="stretch",
        column_config={"rate": st.column_config.ProgressColumn("rate", min_value=0, max_value=1)},
    )


def _miss_order(entry: dict[str, Any]) -> tuple[int, float]:
    # Missed obstacles with the weakest evidence first, then false alarms with the strongest.
    density = float(entry.get("max_density") or 0.0)
    return (0, density) if entry.get("has_obstacle") else (1, -density)


def _is_wrong(entry: dict[str, Any]) -> bool:
    # `correct` (found, centroid in the box) only speaks for obstacle images; an obstacle-free
    # image is wrong only when something was found on it.
    if entry.get("has_obstacle"):
        return not entry.get("correct")
    return bool(entry.get("found"))


def worst_misses(report: dict[str, Any], data_dir: Path, limit: int = 8) -> None:
    """The images the default setting got wrong, worst first, from the report's ``per_image``."""
    from core.io.images import ImageError, resolve_under

    wrong = sorted(
        (e for e in report.get("per_image") or [] if _is_wrong(e)), key=_miss_order
    )[:limit]
    st.subheader("Worst misses at the default setting")
    if not wrong:
        st.success("Every image was classified correctly at the default setting.")
        return
    for column, entry in zip(st.columns(4) * 2, wrong, strict=False):
        name = str(entry.get("name", ""))
        if entry.get("has_obstacle"):
            why = "missed" if not entry.get("found") else "found in the wrong place"
        else:
            why = "false alarm"
        caption = f"{name}: {why}, peak density {_as_float(entry.get('max_density'))}"
        try:
            candidates = [name, f"{name}.png", f"{name}.jpg"]
            path = next(
                (p for c in candidates if (p := resolve_under(data_dir, c)).is_file()), None
            )
            if path is None:
                column.caption(f"{caption} (image not found)")
                continue
            column.image(cache.dataset_image(str(path)), caption=caption, width="stretch")
        except ImageError as err:
            column.caption(f"{caption} ({err})")
