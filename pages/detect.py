"""Detect obstacles: image and rail mask in, anomaly map and detections out."""

import streamlit as st

from ui import common, detect, train

st.title("Detect obstacles on the track")
st.caption(
    "Pick or upload an image, check the rail mask, then move K and theta to see the detections "
    "change live. Settings are kept in the URL, so a link reproduces this view."
)
weights = common.require_weights()

st.subheader("1. Image")
picture = common.picture_input("detect", bind_sample=True, offer_reprojected=True)
if picture is None:
    st.stop()

st.subheader("2. Rail mask")
edited = common.rail_mask_input(picture, weights)
if edited is None:
    st.stop()
with st.expander("Check and correct the rail mask", expanded=True):
    common.mask_editor(picture, edited)
if not common.mask_is_usable(edited.mask):
    st.stop()

st.subheader("3. Detections")
detect.score_picture(weights, picture, edited.mask)
detect.detection_results(weights, picture, edited.mask)

st.subheader("4. Your own camera and line")
detect.calibrate_to_uploads(weights)
train.adapt_to_uploads(weights)
