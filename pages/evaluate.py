"""Evaluate the selected weights on a folder-format dataset, in a background process."""

import streamlit as st

from ui import widgets

st.title("Evaluate on a dataset")
st.caption(
    "Runs `python -m core evaluate` in a separate process: the app stays usable while it works. "
    "Datasets use the folder format (NAME.png, NAME_mask.png, NAME.txt) under the data root."
)
weights = widgets.require_weights()

data_dir = widgets.dataset_picker()
widgets.dataset_generator()
widgets.evaluation_starter(weights, data_dir)
widgets.job_monitor()
widgets.earlier_reports()
widgets.evaluation_results()
