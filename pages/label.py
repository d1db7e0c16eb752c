"""Label a folder: rail masks and obstacles in the seed's folder format, saved safely."""

import streamlit as st

from ui import label

st.title("Label rail masks and obstacles")
st.caption(
    "Open a folder of images under the data root, pre-label the rail mask, correct it with the "
    "brush, polygons or points along the rails, mark obstacles, and save. Saves keep the earlier "
    "version and never overwrite another annotator's work silently."
)
folder = label.folder_picker()
if folder is None:
    st.stop()
picked = label.image_picker(folder)
if picked is None:
    st.stop()
entries, name = picked
draft = label.current_draft(folder, name)
image = label.draft_image(folder, draft)

actions = st.container()
label.conflict_panel(folder, draft)
changed = label.editor(draft, image)
label.actions(actions, folder, draft, entries)
label.refresh(changed)
label.exports(folder)
