"""The Compare page's widgets: what is installed, the crop, the side-by-side grid, swipe and blink.

Order on the page: `plan` (which detectors, which are missing) -> `subject` (the crop compared)
-> `prepare` (reconstructions and maps, once per image) -> `side_by_side` (a fragment: K / theta,
the grid, the table, the sheet download) -> `swipe_or_blink` (a fragment of its own, so moving
the swipe does not redraw the grid).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import streamlit as st

from ui import cache, common, state
from ui.cache import Picture

if TYPE_CHECKING:
    from core.compare import ComparePlan, Comparison

# The grid never uses fewer columns than this, so a small grid keeps the panels' zoom.
MIN_COLUMNS = 4
# The swipe and blink views are enlarged to about this width, pixels kept square.
DETAIL_WIDTH_PX = 448
_VIEWS = ("Swipe", "Blink")


@dataclass(frozen=True, slots=True)
class Subject:
    """The crop-sized image every detector is compared on.

    Attributes:
        name: picture name, for captions and the download's file name.
        image: (H, W, 3) uint8, at most 512 px a side.
        rail_mask: (H, W) uint8 {0, 1}.
        where: "" for a crop-sized picture, else which crop of the frame it is.
    """

    name: str
    image: np.ndarray
    rail_mask: np.ndarray
    where: str = ""


def plan(local: str | None) -> ComparePlan:
    """Which detectors the page compares; says which of the paper's are not installed."""
    with common.user_errors("Could not list the weights"):
        chosen = cache.compare_plan(local)
    report_missing(chosen)
    return chosen


def report_missing(chosen: ComparePlan) -> None:
    """An info line naming the global weights that are absent, and any that cannot run."""
    if not chosen.autoencoders:
        st.info(
            "No auto-encoder is installed yet, so there is no reconstruction to compare: only the "
            "input and the local map are shown. Train them with "
            "`python -m core train weights_recipes/ae_mse.toml` (and ae_ssim, ae_gan, "
            "ae_gan_hist, then the patchdiff_* recipes)."
        )
    if chosen.missing:
        st.caption(
            "Not installed yet (shown once trained into weights_recipes/): "
            + ", ".join(f"`{name}`" for name in chosen.missing)
            + "."
        )
    for name, why in chosen.unusable:
        st.warning(f"`{name}` is left out: {why}.")


def subject(picture: Picture, rail_mask: np.ndarray) -> Subject | None:
    """The picture itself when it is crop-sized, else one crop along its track (a picker)."""
    from core.compare import cut_pair, needs_crop

    if not needs_crop(picture.image.shape):
        return Subject(picture.name, picture.image, rail_mask)
    with common.user_errors("Could not find crops along the track"):
        boxes = cache.track_crops(rail_mask)
    if not boxes:
        st.error("The rail mask has no track to cut a crop from: correct it first.")
        return None
    height, width = picture.image.shape[:2]
    index = st.selectbox(
        f"The auto-encoders reconstruct 224 px crops: this {width}x{height} frame is compared on "
        "one crop along the track (ego track first, near to far)",
        range(len(boxes)),
        format_func=lambda i: (
            f"Crop {i + 1} of {len(boxes)}: {boxes[i].width} px square at "
            f"({boxes[i].left}, {boxes[i].top})"
        ),
        key=state.COMPARE_CROP,
    )
    box = boxes[min(int(index or 0), len(boxes) - 1)]
    image, mask = cut_pair(picture.image, rail_mask, box)
    where = f"crop {boxes.index(box) + 1} of {len(boxes)} at ({box.left}, {box.top})"
    return Subject(picture.name, image, mask, where)


def prepare(chosen: ComparePlan, shown: Subject) -> ComparePlan:
    """Reconstruct and score once (cached); weights that fail to load are left out and named.

    Returns:
        The plan without the weights that failed.
    """
    failures: dict[str, str] = {}
    errors = (ImportError, FileNotFoundError, ValueError, KeyError, OSError, RuntimeError)
    with st.spinner("Reconstructing and scoring..."):
        for name in chosen.autoencoders:
            try:
                cache.reconstruction(name, shown.image)
            except errors as err:
                failures[name] = str(err)
        for name, autoencoder in chosen.patchdiffs:
            if autoencoder in failures:
                continue
            try:
                cache.patchdiff_map(name, autoencoder, shown.image)
            except errors as err:
                failures[name] = str(err)
        if chosen.local:
            try:
                cache.score(chosen.local, shown.image, shown.rail_mask)
            except errors as err:
                failures[chosen.local] = str(err)
    usable = chosen.without(failures)
    for name, why in usable.unusable[len(chosen.unusable) :]:
        st.warning(f"`{name}` is left out: {why}.")
    return usable


def _controls(local: str | None) -> tuple[int, float]:
    from core.detect.pipeline import FALLBACK_KERNEL, FALLBACK_THRESHOLD

    if local:
        default_kernel, default_threshold = common.localise_defaults(local)
    else:
        default_kernel, default_threshold = FALLBACK_KERNEL, FALLBACK_THRESHOLD
    k_col, theta_col = st.columns(2)
    kernel = k_col.slider(
        "K: density kernel (px), for every map",
        1,
        75,
        min(default_kernel, 75),
        step=2,
        key=state.COMPARE_KERNEL,
        help="Side of the box filter that averages each anomaly map into its density rho.",
    )
    threshold = theta_col.slider(
        "theta: density threshold, for every map",
        0.0,
        0.99,
        default_threshold,
        step=0.01,
        key=state.COMPARE_THRESHOLD,
        help="An obstacle is reported where a map's density is strictly above theta.",
    )
    return int(kernel) | 1, float(threshold)


@st.fragment
def side_by_side(chosen: ComparePlan, shown: Subject) -> None:
    """One K and theta for every map, the grid at one zoom, the table and the sheet download.

    A fragment: moving K or theta re-runs only the localisation on the cached maps.
    """
    kernel, threshold = _controls(chosen.local)
    with common.user_errors("Could not compare the detectors"):
        views = cache.comparison(chosen, shown.image, shown.rail_mask, kernel, threshold)
    num_columns = views.grid_shape[1]
    for r, row in enumerate(views.rows):
        columns = st.columns(max(num_columns, MIN_COLUMNS))
        for c, (column, panel) in enumerate(zip(columns[:num_columns], row, strict=True)):
            with column, st.container(key=f"{state.COMPARE_CELL_PREFIX}_{r}_{c}"):
                if panel.image is None:
                    st.info(f"**{panel.title or 'empty'}**: {panel.subtitle}")
                else:
                    st.image(
                        panel.image, caption=f"{panel.title}: {panel.subtitle}", width="stretch"
                    )
    st.caption(
        "Top: the input and each auto-encoder's obstacle-free reconstruction. Bottom: the local "
        "map and each PatchDiff map below its auto-encoder (black = railway, white = anomaly, "
        "blue-grey = off the rail mask), with the density above theta tinted, a yellow box per "
        "region and a cyan cross at the centroid."
    )
    table_col, download_col = st.columns([3, 1])
    table_col.dataframe(views.summary(), hide_index=True, width="stretch")
    with download_col:
        sheet_download(views, shown)


def sheet_download(views: Comparison, shown: Subject) -> None:
    """The whole grid as one PNG; drawn only when the button is clicked."""
    from core.compare import sheet_png

    header = f"{shown.name}{' (' + shown.where + ')' if shown.where else ''}: "
    header += f"K = {views.density_kernel}, theta = {views.threshold:.2f}"

    def png() -> bytes:
        return sheet_png(views.rows, header)

    rows, columns = views.grid_shape
    height, width = shown.image.shape[:2]
    st.download_button(
        "Download the sheet (PNG)",
        png,
        file_name=f"{Path(shown.name).stem}_compare.png",
        mime="image/png",
        on_click="ignore",
        key=state.COMPARE_DOWNLOAD,
        width="stretch",
    )
    st.caption(
        f"{rows} x {columns} panels of {width} x {height} px with their titles, at "
        f"K = {views.density_kernel}, theta = {views.threshold:.2f}."
    )


@st.fragment
def swipe_or_blink(chosen: ComparePlan, shown: Subject) -> None:
    """Swipe between the input and one reconstruction, or blink between them."""
    from core.compare import blink_gif, swipe
    from core.teach import enlarge

    if not chosen.autoencoders:
        st.info("Swipe and blink need a reconstruction: no auto-encoder is installed yet.")
        return
    pick_col, view_col = st.columns(2)
    name = pick_col.selectbox(
        "Reconstruction", chosen.autoencoders, key=state.COMPARE_RECONSTRUCTION
    )
    view = view_col.radio("View", _VIEWS, horizontal=True, key=state.COMPARE_VIEW)
    rebuilt = cache.reconstruction(name, shown.image)
    zoom = max(1, DETAIL_WIDTH_PX // shown.image.shape[1])
    with st.container(key=state.COMPARE_SWIPE_VIEW):
        if view == "Swipe":
            percent = st.slider(
                "Swipe: share of the width showing the input (left)",
                0,
                100,
                50,
                key=state.COMPARE_SWIPE,
                format="%d %%",
            )
            composite = swipe(shown.image, rebuilt, percent / 100, divider_px=1)
            st.image(
                enlarge(composite, zoom),
                caption=f"Left {percent} %: the input; right: the {name} reconstruction.",
            )
            return
        if st.toggle("Alternate automatically", value=True, key=state.COMPARE_ANIMATE):
            st.image(
                blink_gif(enlarge(shown.image, zoom), enlarge(rebuilt, zoom)),
                caption=f"The input and the {name} reconstruction, alternating (GIF colours).",
            )
            return
        show = st.toggle(
            "Show the reconstruction", value=False, key=state.COMPARE_SHOW_RECONSTRUCTION
        )
        st.image(
            enlarge(rebuilt if show else shown.image, zoom),
            caption=f"The {name} reconstruction." if show else "The input.",
        )
