"""The Compare page run headlessly with AppTest: panels, shared K / theta, missing weights.

Global weights are untrained stand-ins saved under test-only names (``ae_test``,
``patchdiff_test``) in the user weights folder, which the suite points at a temporary folder;
the `app_env` fixture (conftest) supplies the stub local weights and clears the caches.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from streamlit.testing.v1 import AppTest
from stubs import write_global_weights

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 120
PAGE = "pages/compare.py"


@pytest.fixture
def global_weights(app_env) -> Path:
    from core.io.weights import user_weights_dir

    write_global_weights(user_weights_dir())
    return user_weights_dir()


def _page() -> AppTest:
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=TIMEOUT_S).run()
    return at.switch_page(PAGE).run()


def _assert_clean(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]


def _captions(at: AppTest) -> list[str]:
    return [caption for image in at.image for caption in image.captions]


def _table(at: AppTest):
    return at.dataframe[0].value.set_index("detector")


def test_every_panel_is_shown_for_a_sample(global_weights):
    at = _page()
    _assert_clean(at)
    assert at.title[0].value == "Compare reconstructions"
    captions = _captions(at)
    # The grid (input, reconstruction; local map, PatchDiff map), then the swipe view.
    assert captions[0] == "Input: 224 x 224 px"
    # The caption states how far the reconstruction is from the input, beside the flat-colour bar.
    assert re.fullmatch(
        r"ae_test: auto-encoder reconstruction, error 0\.\d{3} \(flat colour 0\.\d{3}\)",
        captions[1],
    )
    assert captions[2].startswith("local_rf21: ")
    assert captions[3].startswith("patchdiff_test: ")
    assert captions[4].startswith("Left 50 %: the input; right: the ae_test reconstruction")
    assert len(captions) == 5
    assert list(_table(at).index) == ["local_rf21", "patchdiff_test"]
    # The paper's weights are named as missing until they are trained.
    missing = next(c.value for c in at.caption if c.value.startswith("Not installed yet"))
    for name in ("ae_mse", "ae_gan_hist", "patchdiff_mse", "patchdiff_gan_hist"):
        assert f"`{name}`" in missing
    download = next(b for b in at.get("download_button") if b.label == "Download the sheet (PNG)")
    assert download is not None
    assert any(c.value.startswith("2 x 2 panels of 224 x 224 px") for c in at.caption)


def test_k_and_theta_relocalise_every_map_without_reconstructing_again(global_weights, monkeypatch):
    import core.detect.reconstruction

    calls = []
    original = core.detect.reconstruction.reconstruct_batch

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(core.detect.reconstruction, "reconstruct_batch", counting)
    at = _page()
    _assert_clean(at)
    assert len(calls) == 1  # one auto-encoder, one image: one reconstruction
    assert at.slider(key="compare_theta").value == pytest.approx(0.5)  # the local card's default
    at.slider(key="compare_theta").set_value(0.0).run()
    _assert_clean(at)
    # theta = 0: any positive density is above it, on every map.
    table = _table(at)
    assert table["found"].all()
    assert "nothing above theta" not in _captions(at)[2]
    at.slider(key="compare_theta").set_value(0.99).run()
    assert not _table(at)["found"].any()
    assert "nothing above theta" in _captions(at)[3]
    at.slider(key="compare_K").set_value(21).run()
    _assert_clean(at)
    assert any(c.value.startswith("2 x 2 panels") for c in at.caption)
    assert len(calls) == 1  # K and theta only re-ran the localisation


def test_without_global_weights_the_page_says_what_is_missing(app_env):
    at = _page()
    _assert_clean(at)
    assert any("No auto-encoder is installed yet" in i.value for i in at.info)
    assert any("Swipe and blink need a reconstruction" in i.value for i in at.info)
    missing = next(c.value for c in at.caption if c.value.startswith("Not installed yet"))
    assert missing.count("`") == 2 * 8  # all eight of the paper's global weights
    captions = _captions(at)
    assert captions[0] == "Input: 224 x 224 px" and captions[1].startswith("local_rf21: ")
    assert len(captions) == 2


def test_an_autoencoder_without_patchdiff_leaves_a_named_gap(app_env):
    from core.io.weights import user_weights_dir

    write_global_weights(user_weights_dir(), patchdiff=False)
    at = _page()
    _assert_clean(at)
    assert any("**PatchDiff**: none trained on ae_test yet" in i.value for i in at.info)


def test_a_broken_autoencoder_is_left_out_not_fatal(global_weights):
    # Weights replaced under their card (e.g. mid-training): the sha256 no longer matches.
    path = global_weights / "ae_test.safetensors"
    path.write_bytes(path.read_bytes()[:-8] + b"\0" * 8)
    at = _page()
    _assert_clean(at)
    warnings = [w.value for w in at.warning]
    assert any(w.startswith("`ae_test` is left out") for w in warnings), warnings
    assert any(w.startswith("`patchdiff_test` is left out") for w in warnings), warnings
    assert _captions(at)[0] == "Input: 224 x 224 px"


def test_swipe_and_blink_views(global_weights):
    at = _page()
    at.slider(key="compare_swipe").set_value(25).run()
    _assert_clean(at)
    assert _captions(at)[-1].startswith("Left 25 %: the input")
    at.radio(key="compare_view").set_value("Blink").run()
    _assert_clean(at)
    assert "alternating" in _captions(at)[-1]
    at.toggle(key="compare_animate").set_value(False).run()
    at.toggle(key="compare_show_reconstruction").set_value(True).run()
    _assert_clean(at)
    assert _captions(at)[-1] == "The ae_test reconstruction."


def test_a_full_frame_is_compared_on_a_crop_along_the_track(global_weights):
    at = _page()
    at.selectbox(key="compare_sample").set_value("frame-1-obstacle").run()
    _assert_clean(at)
    crop = at.selectbox(key="compare_crop")
    assert len(crop.options) >= 1 and crop.options[0].startswith("Crop 1 of")
    assert _captions(at)[0] == "Input: 224 x 224 px"
    assert len(_captions(at)) == 5
