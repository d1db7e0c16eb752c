"""Every page run headlessly with AppTest, including bad input.

Custom components (the drawing canvas, the click-on-image component) do not render in AppTest;
their values are injected through session state under the widget's key, as a browser would send
them. The `app_env` fixture (conftest) supplies untrained stub weights and clears the caches.
"""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest
from stubs import png_bytes, write_folder_dataset

from core.mask_edit import ADD_COLOUR

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 120


def _app(page: str | None = None) -> AppTest:
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=TIMEOUT_S).run()
    if page is not None:
        at.switch_page(page).run()
    return at


def _errors(at: AppTest) -> list[str]:
    return [e.value for e in at.error]


def _assert_clean(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]
    assert not _errors(at), _errors(at)


def _metric(at: AppTest, label: str) -> str:
    return next(m.value for m in at.metric if m.label == label)


def _upload(at: AppTest, index: int, name: str, data: bytes, mime: str) -> AppTest:
    at.file_uploader[index].upload(name, data, mime)
    return at.run()


def _to_upload_mode(at: AppTest) -> AppTest:
    at.radio(key="detect_image_source").set_value("upload")
    return at.run()


# ---------------------------------------------------------------------------------------------
# Detect


def test_detect_default_sample_shows_every_output(app_env):
    at = _app()
    _assert_clean(at)
    assert at.title[0].value == "Detect obstacles on the track"
    labels = {b.label for b in at.get("download_button")}
    assert {"Overlay PNG", "Anomaly map PNG", "Anomaly map .npy", "Detections JSON"} <= labels
    # The shared sidebar shows the weights card with its metrics.
    picker = at.sidebar.selectbox(key="weights")
    assert picker.value == "local_rf21"
    assert picker.options == ["local_rf13", "local_rf21"]  # sorted by K_p
    table = at.sidebar.dataframe[0].value
    assert table["metric"].tolist() == [
        "fishy_val / seed",
        "fishy_val / auroc",
        "fishy_val / f1_best",
    ]
    assert table["value"].tolist() == ["900000", "0.5", "0.4"]


@pytest.mark.parametrize("weights", ["patchdiff_test", "ae_test_error"])
def test_detect_scores_with_a_global_detector_picked_in_the_sidebar(app_env, monkeypatch, weights):
    from stubs import write_global_weights

    from core.detect import reconstruction
    from core.io.weights import user_weights_dir

    write_global_weights(user_weights_dir())
    monkeypatch.setitem(reconstruction.ERROR_DETECTORS, "ae_test_error", ("ae_test", "abs"))
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=TIMEOUT_S)
    at.query_params["weights"] = weights  # the picker is bound to the URL, as a shared link
    at.run()
    _assert_clean(at)
    picker = at.sidebar.selectbox(key="weights")
    assert picker.value == weights and weights in picker.options
    assert _metric(at, "Peak density")  # the map was scored and localised
    labels = {b.label for b in at.get("download_button")}
    assert "Anomaly map .npy" in labels


def test_detect_page_calibrates_to_a_few_photos_and_offers_the_result(app_env, monkeypatch):
    import os

    world = np.random.default_rng(1).integers(40, 140, (3, 224, 224, 3), dtype=np.uint8)
    monkeypatch.setattr("core.calibrate.world_reference_crops", lambda *a, **k: world)
    photo = png_bytes(np.full((96, 160, 3), 60, np.uint8), "PNG")  # a darker camera
    at = _app()
    at.file_uploader(key="calibrate_uploads").upload("only.png", photo, "image/png")
    at.run()
    at.button(key="calibrate_start").click().run()
    assert any("at least 16 crops of the footage" in e for e in _errors(at)), _errors(at)
    at = _app()
    for i in range(16):
        at.file_uploader(key="calibrate_uploads").upload(f"p{i}.png", photo, "image/png")
    at.run()
    at.button(key="calibrate_start").click().run()
    _assert_clean(at)
    name = at.session_state["_calibrated_weights"]
    assert name.startswith("local_rf21_camera_")
    card = Path(os.environ["RAILSIGHT_USER_WEIGHTS"]) / f"{name}.json"
    assert card.is_file() and '"target_crops": 16' in card.read_text()
    at.button(key="calibrate_use").click().run()
    assert at.session_state["weights"] == name
    _assert_clean(at)
    # Another visit: the sidebar's picker lists the calibrated weights.
    assert name in _app().sidebar.selectbox(key="weights").options


def test_theta_slider_changes_the_detections(app_env):
    at = _app()
    _assert_clean(at)
    peak = float(_metric(at, "Peak density"))
    # θ just below the peak finds something; at 0.99 (above any untrained map's peak) nothing.
    at.slider(key="theta").set_value(round(max(0.0, peak - 0.05), 2)).run()
    assert _metric(at, "Obstacles") != "none found"
    at.slider(key="theta").set_value(0.99).run()
    _assert_clean(at)
    assert _metric(at, "Obstacles") == "none found"
    assert any("No region" in i.value for i in at.info)


def test_query_params_set_the_view(app_env):
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=TIMEOUT_S)
    at.query_params["theta"] = "0.8"
    at.query_params["K"] = "21"
    at.query_params["sample"] = "crop-2-clear"
    at.run()
    _assert_clean(at)
    assert at.slider(key="theta").value == pytest.approx(0.8)
    assert at.slider(key="K").value == 21
    assert at.selectbox(key="sample").value == "crop-2-clear"


def test_upload_full_frame_jpeg_is_scored_along_the_track(app_env, monkeypatch):
    from stubs import fake_propose_rail_mask

    import core.detect.railmask

    # An untrained proposer may find no rail at all; this test is about the full-frame path.
    monkeypatch.setattr(core.detect.railmask, "propose_rail_mask", fake_propose_rail_mask)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, size=(1080, 1920, 3), dtype=np.uint8)
    at = _to_upload_mode(_app())
    at = _upload(at, 0, "frame.jpg", png_bytes(frame, "JPEG"), "image/jpeg")
    _assert_clean(at)
    detections = next(b for b in at.get("download_button") if b.label == "Detections JSON")
    assert detections is not None
    assert at.radio(key="mask_source_3").value == "proposed"


@pytest.mark.parametrize("page", [None, "pages/teach.py"])
def test_proposed_mask_comes_from_the_picked_detectors_own_proposer(app_env, monkeypatch, page):
    # An adapted detector's card names the proposer fine-tuned with it; `core detect` proposes
    # with that one, so the mask a page shows for an upload must come from it too.
    from stubs import fake_propose_rail_mask

    import core.detect.railmask
    from core.io.weights import load_card, save_weights, user_weights_dir
    from core.models import create_model

    asked = []

    def propose(image, weights="railmask", **modes):
        asked.append(weights)
        return fake_propose_rail_mask(image)

    monkeypatch.setattr(core.detect.railmask, "propose_rail_mask", propose)
    card = {**load_card("local_rf21"), "proposer": "my_line_railmask"}
    adapted = user_weights_dir() / "my_line.safetensors"
    save_weights(create_model("patchclass_k21").eval(), card, adapted)
    photo = np.random.default_rng(0).integers(0, 255, size=(224, 224, 3), dtype=np.uint8)
    prefix = "teach" if page else "detect"
    for weights, proposer in (("my_line", "my_line_railmask"), ("local_rf21", "railmask")):
        asked.clear()
        at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=TIMEOUT_S)
        at.query_params["weights"] = weights
        at = at.run()
        if page:
            at = at.switch_page(page).run()
        at = at.radio(key=f"{prefix}_image_source").set_value("upload").run()
        at = _upload(at, 0, "photo.png", png_bytes(photo, "PNG"), "image/png")
        _assert_clean(at)
        assert asked == [proposer]
        if not page:
            assert at.radio(key="mask_source_3").value == "proposed"
            named = [c.value for c in at.caption if "adapted with my_line" in c.value]
            assert bool(named) == (weights == "my_line")


@pytest.mark.parametrize(
    ("name", "data", "message"),
    [
        ("broken.png", b"\x89PNG\r\n\x1a\n not really a png", "not a readable image"),
        ("notes.jpg", b"hello, this is text", "not a readable image"),
    ],
)
def test_bad_upload_is_reported_without_traceback(app_env, name, data, message):
    at = _upload(_to_upload_mode(_app()), 0, name, data, "image/png")
    assert not at.exception
    assert any(message in e for e in _errors(at)), _errors(at)
    # The app keeps working: back to a sample, everything renders again.
    at.radio(key="detect_image_source").set_value("sample").run()
    _assert_clean(at)


def test_too_large_image_is_refused_before_decoding(app_env):
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.new("1", (9000, 5000)).save(buffer, format="PNG")  # 45 MP, a few kB on disk
    at = _upload(_to_upload_mode(_app()), 0, "huge.png", buffer.getvalue(), "image/png")
    assert not at.exception
    assert any("megapixels" in e for e in _errors(at)), _errors(at)


def test_mask_of_wrong_size_is_refused(app_env):
    at = _app()
    at.radio(key="mask_source_4").set_value("upload").run()
    at = _upload(at, 0, "mask.png", png_bytes(np.zeros((10, 12), np.uint8)), "image/png")
    assert not at.exception
    assert any("exactly the image's size" in e for e in _errors(at)), _errors(at)


def test_uploaded_mask_of_right_size_is_used(app_env):
    at = _app()
    at.radio(key="mask_source_4").set_value("upload").run()
    mask = np.zeros((224, 224), np.uint8)
    mask[:, 80:150] = 255
    at = _upload(at, 0, "mask.png", png_bytes(mask), "image/png")
    _assert_clean(at)
    assert int(at.session_state["_edited_mask"].mask.sum()) == 224 * 70


def _canvas_data(rgba: np.ndarray) -> dict:
    url = "data:image/png;base64," + base64.b64encode(png_bytes(rgba)).decode("ascii")
    return {"drawing": {"raw": {"objects": []}, "data": url}, "backgroundFit": None}


def test_empty_mask_then_draw_apply_and_undo(app_env):
    at = _app()
    at.radio(key="mask_source_4").set_value("draw").run()
    assert not at.exception
    assert any("rail mask is empty" in e for e in _errors(at)), _errors(at)
    # Paint a green band on the (448 x 448) canvas, as the browser would send it, then apply.
    strokes = np.zeros((448, 448, 4), np.uint8)
    strokes[:, 150:300, :3] = ADD_COLOUR
    strokes[:, 150:300, 3] = 153
    at.session_state[f"mask_canvas_{at.session_state['_canvas_revision']}"] = _canvas_data(strokes)
    at.run()
    at.button(key="mask_apply").click().run()
    _assert_clean(at)
    mask = at.session_state["_edited_mask"].mask
    assert mask.shape == (224, 224)
    assert mask[:, 75:150].all() and not mask[:, :75].any() and not mask[:, 150:].any()
    assert _metric(at, "Peak density")  # the detector ran on the drawn mask
    at.button(key="mask_undo").click().run()
    assert any("rail mask is empty" in e for e in _errors(at))


def test_apply_without_strokes_says_so(app_env):
    at = _app()
    at.button(key="mask_apply").click().run()
    _assert_clean(at)
    assert any("Nothing painted" in i.value for i in at.info)


# ---------------------------------------------------------------------------------------------
# Teach


def test_teach_page_click_moves_the_patch(app_env):
    at = _app("pages/teach.py")
    _assert_clean(at)
    assert at.title[0].value == "How the local detector works"
    table = at.dataframe[0].value
    assert {"F1", "AUROC"} <= set(table.columns)
    assert 0.863 in table["F1"].tolist() and 0.535 in table["F1"].tolist()
    assert 0.4 in table["F1"].tolist()  # the stub card's measured F1, read from the card
    at.session_state["teach_click"] = {"x": 10, "y": 20, "width": 448, "height": 448}
    at.run()
    _assert_clean(at)
    assert any("(x, y) = (5, 10)" in c.value for c in at.caption)
    assert any("What each network sees" in m.value for m in at.markdown)


def test_teach_page_keeps_ensembles_out_of_its_receptive_fields(
    app_env, stub_weights_dir, tmp_path, monkeypatch
):
    import shutil

    import core.io.weights
    from core.io.weights import load_weights, save_weights
    from core.models.ensemble import ensemble_of
    from ui import cache, teach

    folder = tmp_path / "weights"
    shutil.copytree(stub_weights_dir, folder)
    members = [load_weights(folder / f"local_rf{k}.safetensors").model for k in (13, 21)]
    card = {"members": [{"receptive_field": 13}, {"receptive_field": 21}]}  # as train_ensemble
    save_weights(ensemble_of(members), card, folder / "local_rf13_rf21.safetensors")
    monkeypatch.setattr(core.io.weights, "WEIGHTS_DIR", folder)
    names = cache.local_weight_names()
    assert "local_rf13_rf21" in names  # offered as a local detector
    assert teach.receptive_fields(names) == {13: "local_rf13", 21: "local_rf21"}
    at = _app("pages/teach.py")
    _assert_clean(at)
    methods = at.dataframe[0].value["method"].tolist()
    assert "RailSight local_rf13_rf21 (mean of K_p 13 + 21)" in methods
    assert "RailSight local_rf21 (K_p = 21)" in methods


# ---------------------------------------------------------------------------------------------
# Evaluate


def test_evaluate_refuses_paths_outside_the_data_root(app_env):
    at = _app("pages/evaluate.py")
    _assert_clean(at)
    at.text_input(key="eval_dataset").input("../../etc").run()
    assert not at.exception
    assert any("outside the data root" in e for e in _errors(at)), _errors(at)
    at.text_input(key="eval_dataset").input("missing").run()
    assert any("no such folder" in e for e in _errors(at))


def test_evaluate_shows_a_report(app_env):
    folder = app_env / "tiny"
    write_folder_dataset(folder, count=3)
    report = {
        "auroc": 0.9,
        "ap": 0.8,
        "fpr95": 0.3,
        "f1_best": 0.75,
        "k_best": 11,
        "theta_best": 0.5,
        "f1_default": 0.7,
        "k": 11,
        "theta": 0.5,
        "n": 2,
        "n_pos": 1,
        "roc": {"fpr": [0.0, 0.5, 1.0], "tpr": [0.0, 0.8, 1.0]},
        "f1_grid": {"kernels": [7, 11], "thresholds": [0.5, 0.6], "f1": [[0.5, 0.6], [0.7, 0.75]]},
        "per_image": [
            # As core.evaluate writes it: `correct` is False on every obstacle-free image.
            {"name": "s0", "has_obstacle": True, "found": False, "correct": False},
            {"name": "s1", "has_obstacle": False, "found": False, "correct": False},
            {"name": "s2", "has_obstacle": False, "found": True, "correct": False},
        ],
        "weights": "local_rf21",
        "data": str(folder),
        "by_obstacle": {
            "group": {"animals": {"n": 1, "found": 0}},
            "category": {"cat": {"n": 1, "found": 0}},
        },
    }
    at = _app("pages/evaluate.py")
    at.text_input(key="eval_dataset").input("tiny").run()
    _assert_clean(at)
    assert not next(b for b in at.button if b.key == "eval_run").disabled
    at.session_state["_eval_report"] = (report, folder)
    at.run()
    _assert_clean(at)
    assert _metric(at, "Pixel AUROC") == "0.900"
    assert len(at.get("plotly_chart")) == 2
    assert len(at.dataframe) == 1 and list(at.dataframe[0].value["obstacle"]) == ["cat"]
    # The missed obstacle (s0) and the false alarm (s2); the correctly quiet s1 is not a miss.
    assert len(at.image) == 2
    assert at.image[0].captions[0].startswith("s0: missed")
    assert at.image[1].captions[0].startswith("s2: false alarm")


def test_evaluate_runs_core_evaluate_in_a_subprocess(app_env):
    import time

    write_folder_dataset(app_env / "tiny")
    at = _app("pages/evaluate.py")
    at.text_input(key="eval_dataset").input("tiny").run()
    at.button(key="eval_run").click().run()
    _assert_clean(at)
    deadline = time.monotonic() + 90
    while "_eval_report" not in at.session_state:
        assert time.monotonic() < deadline, ([e.value for e in at.error], at.main)
        time.sleep(0.5)
        at.run()
    _assert_clean(at)
    report, folder = at.session_state["_eval_report"]
    assert report["n"] == 4 and report["n_pos"] == 2
    assert folder.name == "tiny"
    assert _metric(at, "Images (with obstacle)") == "4 (2)"


def test_real_world_crop_sample(real_world_env):
    # The one AppTest that renders a real world crop (seconds): the default sample, as shipped.
    at = _app()
    _assert_clean(at)
    mask = at.session_state["_edited_mask"].mask
    assert mask.shape == (224, 224) and mask.any()
    assert at.radio(key="mask_source_4").value == "exact"


def test_teach_page_on_a_full_frame_starts_at_the_obstacle(app_env):
    at = _app("pages/teach.py")
    at.selectbox(key="teach_sample").set_value("frame-1-obstacle").run()
    _assert_clean(at)
    # The stand-in frame's obstacle box is (915, 756, 1005, 846): its centre is (960, 801).
    assert any("(x, y) = (960, 801)" in c.value for c in at.caption), [c.value for c in at.caption]
    assert len(at.image) == 1 + 1 + 5  # the patch sheet, the maps sheet, five pipeline panels


def test_failed_evaluation_shows_its_log(app_env):
    import time

    broken = app_env / "broken"
    broken.mkdir()
    (broken / "s0.png").write_bytes(b"not an image")
    (broken / "s0_mask.png").write_bytes(b"not a mask either")
    (broken / "s0.txt").write_text("0 0 0 0 0\n")
    at = _app("pages/evaluate.py")
    at.text_input(key="eval_dataset").input("broken").run()
    at.button(key="eval_run").click().run()
    deadline = time.monotonic() + 90
    while not _errors(at):
        assert time.monotonic() < deadline
        time.sleep(0.5)
        at.run()
    assert not at.exception
    assert "failed (exit" in _errors(at)[0]
    at.button(key="job_dismiss").click().run()
    _assert_clean(at)


def test_discard_and_reset_the_mask(app_env):
    at = _app()
    original = at.session_state["_edited_mask"].mask.copy()
    strokes = np.zeros((448, 448, 4), np.uint8)
    strokes[:100, :100, :3] = ADD_COLOUR
    strokes[:100, :100, 3] = 200
    revision = at.session_state["_canvas_revision"]
    at.session_state[f"mask_canvas_{revision}"] = _canvas_data(strokes)
    at.run()
    assert any("not applied yet" in c.value for c in at.caption)
    at.button(key="mask_discard").click().run()
    assert at.session_state["_canvas_revision"] == revision + 1
    assert (at.session_state["_edited_mask"].mask == original).all()
    at.session_state[f"mask_canvas_{revision + 1}"] = _canvas_data(strokes)
    at.run()
    at.button(key="mask_apply").click().run()
    assert not (at.session_state["_edited_mask"].mask == original).all()
    at.button(key="mask_reset").click().run()
    _assert_clean(at)
    assert (at.session_state["_edited_mask"].mask == original).all()


def test_bad_query_params_are_ignored(app_env):
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=TIMEOUT_S)
    for key, value in {"K": "10", "theta": "banana", "sample": "nope", "weights": "x"}.items():
        at.query_params[key] = value
    at.run()
    _assert_clean(at)
    assert at.selectbox(key="sample").value == "crop-1-obstacle"
    assert at.selectbox(key="weights").value == "local_rf21"
    assert at.slider(key="theta").value == pytest.approx(0.5)
    # An even K from a hand-edited link is taken to the next odd kernel, not an error.
    assert any(c.startswith("Detections (K = 11,") for image in at.image for c in image.captions)


@pytest.mark.parametrize("page", [None, "pages/teach.py", "pages/evaluate.py"])
def test_no_weights_installed_says_so(app_env, monkeypatch, tmp_path, page):
    import core.io.weights

    monkeypatch.setattr(core.io.weights, "WEIGHTS_DIR", tmp_path / "empty")
    at = _app(page)
    assert not at.exception
    assert any("No local-detector weights" in e for e in _errors(at)), _errors(at)
