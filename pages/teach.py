"""Teach the method: what the network sees, every receptive field, the pipeline step by step."""

import streamlit as st

from ui import cache, common, teach

st.title("How the local detector works")
weights = common.require_weights(local_only=True)
names = cache.local_weight_names()
teach.method_comparison(names)

st.subheader("1. Pick an image")
picture = common.picture_input("teach")
if picture is None:
    st.stop()
rail_mask = teach.teach_rail_mask(picture, weights)
if rail_mask is None:
    st.stop()
fields = teach.receptive_fields(names)

st.subheader("2. The patch the network sees")
st.caption(
    "Each pixel is classified from the square around it and nothing else. Squares: one per K_p."
)
teach.patch_explorer(picture, fields)

st.subheader("3. Anomaly maps for every receptive field")
teach.maps_side_by_side(picture, rail_mask, fields)

st.subheader(f"4. From anomaly map to detection ({weights})")
teach.pipeline_walkthrough(weights, picture, rail_mask)
