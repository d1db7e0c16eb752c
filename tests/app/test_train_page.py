"""The Train page ("Adapt to your line"): form checks, and one real adaptation in a subprocess."""

from __future__ import annotations

import os
import time
from pathlib import Path

from streamlit.testing.v1 import AppTest
from stubs import write_line_frames

ROOT = Path(__file__).resolve().parents[2]


def _app() -> AppTest:
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=120).run()
    return at.switch_page("pages/train.py").run()


def _errors(at: AppTest) -> list[str]:
    return [e.value for e in at.error]


def _record_adaptation_starts(monkeypatch) -> dict:
    """`ui.state.start_adaptation` replaced: it records its arguments and starts nothing."""
    import ui.state

    started = {}

    def fake_start(frames_dir, name, **kwargs):
        started.update(frames_dir=frames_dir, name=name, **kwargs)
        raise ui.state.TrainingBusy("stand-in: nothing started")

    monkeypatch.setattr(ui.state, "start_adaptation", fake_start)
    return started


def test_train_page_refuses_folders_outside_the_root_and_bad_names(app_env):
    at = _app()
    assert not at.exception
    at.text_input(key="train_frames").input("../outside").run()
    assert any("outside" in e for e in _errors(at)), _errors(at)
    write_line_frames(app_env / "line", count=2)
    at.text_input(key="train_frames").input("line").run()
    assert not _errors(at), _errors(at)
    assert any("2 frames, 2 with a rail mask" in c.value for c in at.caption)
    at.text_input(key="train_name").input("local_rf21").run()  # a shipped name
    assert any("shipped weights name" in e for e in _errors(at))
    assert at.button(key="train_start").disabled
    at.text_input(key="train_name").input("my line!").run()
    assert any("A name is" in e for e in _errors(at))


def test_train_page_adapts_in_a_subprocess_and_the_picker_lists_the_result(app_env):
    write_line_frames(app_env / "line", count=6)
    at = _app()
    at.text_input(key="train_frames").input("line").run()
    at.text_input(key="train_name").input("my_line").run()
    at.number_input(key="train_steps").set_value(20).run()
    at.checkbox(key="train_world").uncheck().run()
    assert not at.button(key="train_start").disabled
    at.button(key="train_start").click().run()
    assert not at.exception and not _errors(at), _errors(at)
    deadline = time.monotonic() + 400
    while "_adapted_weights" not in at.session_state:
        assert time.monotonic() < deadline, (_errors(at), at.main)
        assert not _errors(at), _errors(at)
        time.sleep(1.0)
        at.run()
    assert at.session_state["_adapted_weights"] == "my_line"
    weights = Path(os.environ["RAILSIGHT_USER_WEIGHTS"]) / "my_line.safetensors"
    assert weights.is_file() and weights.with_suffix(".json").is_file()
    assert weights.with_suffix(".toml").is_file()  # the recipe that made them
    table = at.dataframe[0].value
    assert list(table["weights"]) == ["before", "after"]
    at.button(key="train_use").click().run()
    assert at.session_state["weights"] == "my_line"
    # A new visit (another session): the sidebar's picker lists the adapted weights.
    fresh = AppTest.from_file(str(ROOT / "app.py"), default_timeout=120).run()
    assert "my_line" in fresh.sidebar.selectbox(key="weights").options


def test_detect_page_adapts_to_a_handful_of_uploaded_photos(app_env, monkeypatch):
    from stubs import png_bytes

    started = _record_adaptation_starts(monkeypatch)
    photo = png_bytes(__import__("numpy").full((90, 160, 3), 128, "uint8"), "PNG")
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=120).run()
    uploader = at.file_uploader(key="adapt_uploads")
    for i in range(2):
        uploader.upload(f"p{i}.png", photo, "image/png")
    at.run()
    at.button(key="adapt_uploads_start").click().run()
    assert any("give 5 to 20 photos, got 2" in e for e in _errors(at)), _errors(at)
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=120).run()
    for i in range(6):
        at.file_uploader(key="adapt_uploads").upload(f"p{i}.png", photo, "image/png")
    at.run()
    at.button(key="adapt_uploads_start").click().run()
    assert started, _errors(at)
    assert started["propose"] is True and started["steps"] == 200
    assert started["name"].startswith("local_rf21_photos_")
    written = sorted(p.name for p in Path(started["frames_dir"]).glob("*.png"))
    assert written == [f"p{i}.png" for i in range(6)]
    assert any("stand-in: nothing started" in e for e in _errors(at))


def test_train_page_passes_the_form_to_the_adaptation(app_env, monkeypatch):
    started = _record_adaptation_starts(monkeypatch)
    write_line_frames(app_env / "line", count=2)
    at = _app()
    at.text_input(key="train_frames").input("line").run()
    at.number_input(key="train_steps").set_value(120).run()
    at.checkbox(key="train_propose").uncheck().run()
    at.checkbox(key="train_railmask").check().run()
    at.button(key="train_start").click().run()
    assert started["frames_dir"] == (app_env / "line").resolve()
    assert started["name"] == "local_rf21_line"
    assert (started["steps"], started["propose"], started["world"], started["railmask"]) == (
        120,
        False,
        True,
        True,
    )
    assert started["ensemble"] == () and started["far_bias"] == 0.0
    assert any("stand-in: nothing started" in e for e in _errors(at))
    at.checkbox(key="train_ensemble").check().run()
    at.button(key="train_start").click().run()
    # The pair is adapted the way it was measured on the stand-in line: far-away pastes too.
    assert started["ensemble"] == ("local_rf51",) and started["far_bias"] == 2.0


def test_train_page_adapts_a_shipped_pair_with_far_away_pastes(app_env, monkeypatch):
    import ui.cache

    started = _record_adaptation_starts(monkeypatch)
    real_card = ui.cache.weight_card

    def card_of_a_pair(name):  # the base plays a shipped pair such as local_rf21_rf51
        card = real_card(name)
        return {**card, "model": "ensemble"} if name == "local_rf21" else card

    monkeypatch.setattr(ui.cache, "weight_card", card_of_a_pair)
    write_line_frames(app_env / "line", count=2)
    at = _app()
    at.text_input(key="train_frames").input("line").run()
    # A pair is adapted member by member: no partner to add, and the pair's far-away pastes.
    assert not [c for c in at.checkbox if c.key == "train_ensemble"]
    at.button(key="train_start").click().run()
    assert started["ensemble"] == () and started["far_bias"] == 2.0, _errors(at)


def test_start_adaptation_names_each_ensemble_member_to_core_adapt(app_env, monkeypatch):
    import types

    import ui.state

    calls = {}

    def fake_start_job(kind, args, **kwargs):
        calls.update(kind=kind, args=args)
        return types.SimpleNamespace(process=types.SimpleNamespace(pid=os.getpid()))

    monkeypatch.setattr(ui.state, "start_job", fake_start_job)
    try:
        ui.state.start_adaptation(
            app_env / "line",
            "two",
            base="local_rf21",
            steps=40,
            propose=True,
            world=True,
            ensemble=("local_rf13",),  # the test environment ships local_rf13 and local_rf21
            far_bias=2.0,
        )
    finally:
        ui.state._adapt_lock().unlink(missing_ok=True)
    args = calls["args"]
    assert calls["kind"] == "adapt" and args.count("--ensemble") == 1
    assert args[args.index("--far-bias") + 1] == "2"
    assert Path(args[args.index("--ensemble") + 1]).name == "local_rf13.safetensors"
    assert Path(args[args.index("--base") + 1]).name == "local_rf21.safetensors"
