"""The Teach page's widgets: the method and its numbers, the patch explorer, maps per K_p."""

from __future__ import annotations

from typing import Any

import numpy as np
import streamlit as st

from ui import cache, common, state
from ui.cache import Picture

# Paper, Table I/II (FishyRails, local method, K_p = 21): quoted, not measured here.
PAPER_RESULTS = {
    "RailSight paper, local (K_p = 21)": {"f1": 0.863, "auroc": 0.926},
    "DeepLabV3 baseline (paper)": {"f1": 0.535, "auroc": 0.817},
}


def headline_metrics(card: dict[str, Any]) -> dict[str, float | str]:
    """The F1 and AUROC a card reports, preferring FishyRails-like test sets.

    Returns:
        ``{"f1": ..., "auroc": ..., "where": "dataset / split"}`` with whatever was found.
    """
    rows = common.flatten_metrics(card.get("metrics", {}))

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


def teach_rail_mask(picture: Picture, weights: str) -> np.ndarray | None:
    """The world's exact mask for samples, else the one `weights` proposes (None: reported)."""
    if picture.exact_mask is not None:
        return picture.exact_mask
    with common.user_errors("Could not propose a rail mask for this image"):
        mask = cache.propose_mask(picture.image, cache.detector_proposer(weights))
    return mask if common.mask_is_usable(mask) else None


def receptive_fields(names: list[str]) -> dict[int, str]:
    """K_p -> weights name for every installed single-network local detector.

    Ensembles (``local_rf21_rf51``, adapted pairs) are left out: their K_p is their widest
    member's, and the page's squares and maps are one network's each.
    """
    found = {}
    for name in names:
        card = cache.weight_card(name)
        k_p = common._receptive_field(card)
        if k_p and card.get("model") != "ensemble":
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
    with common.user_errors("Could not score with every receptive field"):
        sheet = cache.maps_by_receptive_field(tuple(fields.values()), picture.image, rail_mask)
    st.image(sheet, width="stretch")
    st.caption(
        "Black = railway, white = anomaly ('not railway'), grey = outside the rail mask "
        "(ignored). A small K_p sees too little to be sure; a large one starts to read context."
    )


def pipeline_walkthrough(weights: str, picture: Picture, rail_mask: np.ndarray) -> None:
    """The localisation pipeline for the chosen weights, with its own K and theta sliders."""
    default_kernel, default_threshold = common.localise_defaults(weights)
    k_col, theta_col = st.columns(2)
    kernel = k_col.slider(
        "K: density kernel (px)", 1, 75, default_kernel, step=2, key=state.TEACH_KERNEL
    )
    threshold = theta_col.slider(
        "theta: threshold", 0.0, 0.99, default_threshold, step=0.01, key=state.TEACH_THRESHOLD
    )
    with common.user_errors("Could not run the pipeline"):
        steps = cache.teach_steps(weights, picture.image, rail_mask, int(kernel) | 1, threshold)
    common.pipeline_panels(steps)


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
higher AUROC). Pixel AUROC rewards a smooth map as well as a right one: blurring the map raises it
without finding one more obstacle. When two maps differ in smoothness, F1 is the fairer figure.
"""


def _field_label(card: dict) -> str:
    """"K_p = 21", or "mean of K_p 21 + 51" for an ensemble card."""
    if card.get("model") == "ensemble":
        fields = [str(m.get("receptive_field") or "?") for m in card.get("members", [])]
        return f"mean of K_p {' + '.join(fields)}"
    return f"K_p = {common._receptive_field(card)}"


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
                "method": f"RailSight {name} ({_field_label(card)})",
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
