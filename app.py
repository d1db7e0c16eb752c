"""RailSight app: ``streamlit run app.py``.

The frame of the app: page config, session state, the shared sidebar (weights picker and card) and
the page router. A page is added by writing ``pages/<name>.py`` and one line in `PAGES`.
"""

from __future__ import annotations

from dataclasses import dataclass

import streamlit as st

from ui import common, state


@dataclass(frozen=True, slots=True)
class PageEntry:
    """One page of the app: its script, title, icon and whether it opens first."""

    path: str
    title: str
    icon: str
    is_default: bool = False


PAGES = (
    PageEntry("pages/detect.py", "Detect", ":material/search:", is_default=True),
    PageEntry("pages/teach.py", "Teach the method", ":material/school:"),
    PageEntry("pages/compare.py", "Compare reconstructions", ":material/compare:"),
    PageEntry("pages/evaluate.py", "Evaluate", ":material/monitoring:"),
    PageEntry("pages/label.py", "Label", ":material/draw:"),
    PageEntry("pages/reproject.py", "Reproject", ":material/straighten:"),
    PageEntry("pages/train.py", "Adapt to your line", ":material/model_training:"),
)


def main() -> None:
    st.set_page_config(page_title="RailSight", page_icon=":material/train:", layout="wide")
    state.init()
    router = st.navigation(
        [st.Page(p.path, title=p.title, icon=p.icon, default=p.is_default) for p in PAGES]
    )
    common.sidebar()
    router.run()


main()
