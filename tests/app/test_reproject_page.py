"""The Reproject page headless (AppTest): renders, live pitch slider, hand-over to Detect/Label.

Samples are the instant stand-in frames of `app_env` (1920x1080), so the mask is reprojected at
that size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from streamlit.testing.v1 import AppTest

from ui import state

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 60


def _page() -> AppTest:
    return AppTest.from_file(str(ROOT / "pages" / "reproject.py"), default_timeout=TIMEOUT_S).run()


def _assert_clean(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]


def _rail_caption(at: AppTest) -> str:
    return next(c.value for c in at.caption if "rail pixels" in c.value)


def _hand_to_detect(at: AppTest) -> state.Reprojected:
    at.button(key=state.REPROJECT_USE_DETECT).click().run()
    _assert_clean(at)
    return at.session_state[state.REPROJECTED_FOR_DETECT]


def test_page_renders_a_mask_over_a_world_frame(app_env):
    at = _page()
    _assert_clean(at)
    assert at.title[0].value == "Reproject a track map into the camera"
    assert "over frame-1-obstacle" in _rail_caption(at)
    labels = {b.label for b in at.get("download_button")}
    assert {"Download mask PNG", "Download camera TOML"} <= labels
    assert at.number_input(key=f"{state.REPROJECT_CAMERA_PREFIX}width").value == 1920


def test_pitch_slider_changes_the_mask(app_env):
    at = _page()
    before, caption = _hand_to_detect(at), _rail_caption(at)
    at.slider(key=state.REPROJECT_PITCH).set_value(9.0).run()
    _assert_clean(at)
    after = _hand_to_detect(at)
    assert before.mask.shape == after.mask.shape == (1080, 1920)
    assert (before.mask != after.mask).any() and _rail_caption(at) != caption
    # Looking further down moves the far end of the track up the frame.
    assert np.flatnonzero(after.mask.any(1))[0] < np.flatnonzero(before.mask.any(1))[0]


def _detect_page_inputs() -> None:
    # The Detect page's image and rail-mask inputs, as pages/detect.py calls them (without the
    # scoring that follows, which would take seconds on a full frame).
    from ui import common

    picture = common.picture_input("detect", bind_sample=True, offer_reprojected=True)
    common.rail_mask_input(picture)


def test_use_in_detect_is_the_detect_pages_rail_mask(app_env):
    at = _page()
    handed = _hand_to_detect(at)
    assert handed.name == "frame-1-obstacle" and handed.image.shape == (1080, 1920, 3)
    assert set(np.unique(handed.mask)) == {0, 1}
    detect = AppTest.from_function(_detect_page_inputs, default_timeout=TIMEOUT_S)
    detect.session_state[state.REPROJECTED_FOR_DETECT] = handed
    detect.run()
    assert not detect.exception, [e.value for e in detect.exception]
    assert detect.radio(key="detect_image_source_reprojected").value == "reprojected"
    mask_source = next(r for r in detect.radio if r.key.startswith(state.MASK_SOURCE))
    assert mask_source.value == "reprojected"
    np.testing.assert_array_equal(detect.session_state["_edited_mask"].mask, handed.mask)
    # A picture of another size is not offered the mask.
    detect.radio(key="detect_image_source_reprojected").set_value("sample").run()
    detect.selectbox(key=state.SAMPLE).set_value("crop-1-obstacle").run()
    mask_source = next(r for r in detect.radio if r.key.startswith(state.MASK_SOURCE))
    assert "reprojected" not in mask_source.options
    assert any("does not fit this 224x224 image" in c.value for c in detect.caption)


def test_use_in_label_and_calibration_import(app_env):
    at = _page()
    at.button(key=state.REPROJECT_USE_LABEL).click().run()
    _assert_clean(at)
    handed = at.session_state[state.REPROJECTED_FOR_LABEL]
    assert handed.mask.shape == (1080, 1920) and handed.name == "frame-1-obstacle"
    toml = b"[intrinsics]\nwidth = 1280\nheight = 720\nfx = 1100.0\nfy = 1100.0\n"
    at.file_uploader(key=state.REPROJECT_CALIBRATION).upload("cab.toml", toml, "application/toml")
    at.run()
    assert at.number_input(key=f"{state.REPROJECT_CAMERA_PREFIX}fx").value == 1100.0
    assert at.number_input(key=f"{state.REPROJECT_CAMERA_PREFIX}cx").value == 639.5
    bad = b"[intrinsics]\nwidth = 1280\n"
    at.file_uploader(key=state.REPROJECT_CALIBRATION).upload("bad.toml", bad, "application/toml")
    at.run()
    assert any("missing intrinsics" in e.value for e in at.error)
