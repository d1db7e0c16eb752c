"""The Train page in a real browser (Debian Chromium via Playwright): adapt on a tiny folder.

Types the frames folder, names the weights, sets 20 steps without the world mix, starts the
adaptation, waits for the background process to finish (the page polls it once a second) and
checks that the new weights are on disk beside their card and recipe, that the before/after
table is shown, and that the sidebar's weights picker offers them. Skipped without
/usr/bin/chromium; a minute or two on a quiet machine.
"""

from __future__ import annotations

import json

import pytest
from browser import CHROMIUM, open_tab, serve_app, settle
from stubs import write_line_frames

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]


def test_adapt_through_the_train_page(tmp_path):
    data_root = tmp_path / "data"
    write_line_frames(data_root / "line", count=6)
    with serve_app(tmp_path, data_root) as url, open_tab() as page:
        try:
            _adapt(page, url, tmp_path)
        except BaseException:
            page.screenshot(path=str(tmp_path / "failure.png"))
            raise


def _adapt(page, url, work):
    page.goto(url)  # the app's router first: a fresh server would serve /train as a bare script
    settle(page)
    page.get_by_role("link", name="Adapt to your line").click()
    settle(page)
    page.get_by_role("textbox", name="Folder of your frames").fill("line")
    page.keyboard.press("Enter")
    settle(page)
    assert page.get_by_text("6 frames, 6 with a rail mask.").is_visible()
    name = page.get_by_role("textbox", name="Name of the new weights")
    name.fill("browser_line")
    name.press("Enter")
    settle(page)
    steps = page.get_by_role("spinbutton", name="Fine-tuning steps")
    steps.fill("20")
    steps.press("Enter")
    settle(page)
    page.get_by_text("Mix in a small part of the embedded world").click()
    settle(page)
    page.get_by_role("button", name="Adapt local_rf21 to these frames").click()
    # The child process pastes obstacles, scores the base, trains 20 steps and scores again.
    page.get_by_text("It is in the weights picker now").wait_for(timeout=420_000)
    weights = work / "user_weights" / "browser_line.safetensors"
    card = json.loads(weights.with_suffix(".json").read_text())
    assert card["adapt"]["base"] == "local_rf21"
    assert card["resolved_config"]["train"]["steps"] == 20
    assert weights.with_suffix(".toml").is_file()
    table = page.locator("[data-testid='stDataFrame']").last
    table.wait_for()
    # The sidebar's picker offers the new weights (its list is re-read after the run).
    page.locator("[data-testid='stSidebar'] [data-testid='stSelectbox']").first.click()
    assert page.get_by_role("option", name="browser_line").is_visible()
