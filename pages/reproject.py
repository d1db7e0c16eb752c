"""Reproject a track map into the camera: a rail mask from geometry, checked over an image."""

import streamlit as st

from ui import common, reproject

st.title("Reproject a track map into the camera")
st.caption(
    "A rail mask from the camera's calibration, a map of the track and where the train stands "
    "on it, instead of from the pixels. Nudge the mounting until the mask sits on the rails, "
    "then hand it to the Detect or Label page."
)

st.subheader("1. Camera")
camera = reproject.camera_input()

st.subheader("2. Track map and pose")
choice = reproject.track_input()
if choice is None:
    st.stop()

st.subheader("3. Image to check against (optional)")
picture = common.picture_input("reproject", frames_only=True)

st.subheader("4. Nudge the mounting")
reproject.live_view(camera, choice, picture)
