"""Adapt the detector to your own line: frames + rail masks in, fine-tuned weights out."""

import streamlit as st

from ui import common, train

st.title("Adapt the detector to your line")
st.caption(
    "The method needs nothing but obstacle-free frames of a line with their rail masks. "
    "`python -m core adapt` cuts crops along the track, pastes synthetic obstacles onto them, "
    "fine-tunes the selected weights in a separate process and picks K and theta on frames it "
    "held out; the new weights then appear in the picker."
)
base = common.require_weights()

frames_dir = train.frames_picker()
request = train.adapt_form(base, frames_dir)
train.adapt_starter(base, request)
train.adapt_monitor()
train.adapt_results()
