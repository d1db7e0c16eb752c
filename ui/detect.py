"""The Detect page's widgets: the K / theta controls, the detections and their downloads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import streamlit as st

from ui import cache, common, state
from ui.cache import Picture


def localise_controls(weights: str) -> tuple[int, float, float]:
    """K, theta and the overlay opacity, bound to the URL; defaults from the weights' card."""
    default_kernel, default_threshold = common.localise_defaults(weights)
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
    with common.user_errors("Could not score the image"):
        cache.score(weights, picture.image, rail_mask)


@st.fragment
def detection_results(weights: str, picture: Picture, rail_mask: np.ndarray) -> None:
    """Live K / theta / opacity sliders and every output that depends on them.

    A fragment: moving a slider re-runs only localisation on the cached anomaly map.
    """
    kernel, threshold, opacity = localise_controls(weights)
    with common.user_errors("Could not localise obstacles"):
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
    common.pipeline_panels(views.steps)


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


def calibrate_to_uploads(base: str) -> None:
    """The Detect page's camera calibration: a few photos in, calibrated weights in the picker.

    Seconds to a minute and no training (`core.calibrate.calibrate_photos`); the weights join the
    user's weights under ``BASE_camera_STAMP``.
    """
    import time

    from core.calibrate import calibrate_photos
    from core.io.weights import user_weights_dir

    title = "Calibrate the detector to your camera (a few frames or 16+ crops, no training)"
    with st.expander(title):
        st.caption(
            "Upload obstacle-free photos from one camera: full frames (their rail masks are "
            "proposed, each gives several crops along the track) or at least 16 crops. The crops "
            "show how this camera's colour, exposure and sharpness differ from the embedded "
            "world's, and the network's normalisation is moved to match, in about a minute. "
            "Nothing is trained and no labels are needed. Photos with obstacles in them make the "
            "result more cautious: it finds fewer obstacles than after obstacle-free photos, and "
            "flags no more clean track."
        )
        photos = st.file_uploader(
            "Photos from your camera",
            type=common.PHOTO_TYPES,
            accept_multiple_files=True,
            key=state.CALIBRATE_UPLOADS,
        )
        if st.button(f"Calibrate {base}", disabled=not photos, key=state.CALIBRATE_START):
            name = f"{Path(base).stem}_camera_{time.strftime('%Y%m%d-%H%M%S')}"
            with st.spinner("Calibrating..."), common.user_errors("Could not calibrate"):
                calibrate_photos(
                    [(p.name, p.getvalue()) for p in photos],
                    base,
                    user_weights_dir() / f"{name}.safetensors",
                )
            st.session_state[state.CALIBRATED] = name
            cache.forget_weight_lists()  # the picker lists the new weights from now on
            st.rerun()
        name = st.session_state.get(state.CALIBRATED)
        if name:
            st.success(f"Wrote {name}: it is in the weights picker.")
            st.button(
                f"Use {name}", key=state.CALIBRATE_USE, on_click=state.use_weights, args=(name,)
            )
