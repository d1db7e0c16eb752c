"""Evaluate the selected weights on a folder-format dataset, in a background process."""

import streamlit as st

from ui import common, evaluate

st.title("Evaluate on a dataset")
st.caption(
    "Runs `python -m core evaluate` in a separate process: the app stays usable while it works. "
    "Datasets use the folder format (NAME.png, NAME_mask.png, NAME.txt) under the data root."
)
weights = common.require_weights()

data_dir = evaluate.dataset_picker()
evaluate.dataset_generator()
evaluate.evaluation_starter(weights, data_dir)
evaluate.job_monitor()
evaluate.earlier_reports()
evaluate.evaluation_results()
