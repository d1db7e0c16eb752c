"""Compare reconstructions: the input, each reconstruction and every map side by side."""

import streamlit as st

from ui import common, compare

st.title("Compare reconstructions")
st.caption(
    "The global method rebuilds an obstacle-free image with an auto-encoder and lets PatchDiff "
    "say where image and reconstruction differ; the local method judges the image alone. Here "
    "they run on one image at one zoom, and one K and theta localise every map."
)
local = common.require_weights(local_only=True)
plan = compare.plan(local)

st.subheader("1. Image")
picture = common.picture_input("compare")
if picture is None:
    st.stop()

st.subheader("2. Rail mask")
edited = common.rail_mask_input(picture, local)
if edited is None:
    st.stop()
with st.expander("Check and correct the rail mask"):
    common.mask_editor(picture, edited)
if not common.mask_is_usable(edited.mask):
    st.stop()
shown = compare.subject(picture, edited.mask)
if shown is None:
    st.stop()

st.subheader("3. Side by side")
plan = compare.prepare(plan, shown)
compare.side_by_side(plan, shown)

st.subheader("4. Swipe or blink")
compare.swipe_or_blink(plan, shown)
