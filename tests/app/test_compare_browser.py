"""The Compare page in a real browser (Debian Chromium via Playwright), as a user would use it.

Uploads a 224 px crop and its rail mask, checks that every cell of the comparison grid shows its
panel (the input, the test auto-encoder's reconstruction, the local map and the PatchDiff map,
plus any shipped global weights the server finds), moves theta and K and sees the maps redrawn,
moves the swipe, then downloads the sheet and decodes it: its size must be that of the grid shown.

The global weights are untrained stand-ins under test-only names in the server's user weights
folder (the local detector is the shipped one, or the stubs where none is shipped; see
tests/app/browser.py). Skipped where /usr/bin/chromium is missing.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
from browser import CHROMIUM, open_tab, serve_app, settle
from stubs import fake_demo_frame, png_bytes, write_global_weights

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]

CELL = re.compile(r"st-key-compare_cell_(\d+)_(\d+)")


def _crop() -> tuple[np.ndarray, np.ndarray]:
    """A 224 px track crop with a red box on the track, and its rail mask."""
    frame = fake_demo_frame(5, width=448, height=448)
    return frame.image[224:, 112:336].copy(), frame.rail_mask[224:, 112:336].copy()


def _cells(page) -> dict[tuple[int, int], str]:
    """Grid cell (row, column) -> its text (the panel's caption or the placeholder's message)."""
    found = page.evaluate(
        """() => [...document.querySelectorAll("[class*='st-key-compare_cell_']")]
            .map(e => [e.className, e.innerText])"""
    )
    cells = {}
    for class_name, text in found:
        match = CELL.search(class_name)
        if match:
            cells[(int(match[1]), int(match[2]))] = text.strip()
    return cells


def _src(page, row: int, column: int) -> str:
    return page.locator(f".st-key-compare_cell_{row}_{column} img").first.get_attribute("src")


def test_compare_page_in_the_browser(tmp_path):
    data_root = tmp_path / "data"
    data_root.mkdir()
    write_global_weights(tmp_path / "user_weights")  # serve_app's user weights folder
    with serve_app(tmp_path, data_root) as url, open_tab() as page:
        try:
            _compare(page, url, tmp_path)
        except BaseException:
            page.screenshot(path=str(tmp_path / "failure.png"), full_page=True)
            print(f"failure screenshot: {tmp_path / 'failure.png'}")
            raise


def _compare(page, url, work):
    from playwright.sync_api import expect

    from core.compare import sheet_shape
    from core.io.images import read_image

    image, mask = _crop()
    image_path, mask_path = work / "crop.png", work / "crop_mask.png"
    image_path.write_bytes(png_bytes(image))
    mask_path.write_bytes(png_bytes(mask * 255))

    page.goto(url)  # the app's router first: a fresh server would serve /compare as a bare script
    settle(page, 1.0)
    page.get_by_role("link", name="Compare reconstructions").click()
    settle(page, 1.0)
    assert page.get_by_text("Compare reconstructions", exact=True).first.is_visible()

    # Upload the crop and its rail mask.
    page.get_by_role("radiogroup", name="Image").get_by_text("Upload", exact=True).click()
    settle(page)
    page.locator("input[type='file']").first.set_input_files(str(image_path))
    settle(page, 1.0)
    page.get_by_text("Upload a mask", exact=True).click()
    settle(page)
    page.locator("input[type='file']").nth(1).set_input_files(str(mask_path))
    settle(page, 1.0)
    page.wait_for_selector(".st-key-compare_cell_1_1 img", timeout=120_000)
    settle(page)
    assert page.locator("[data-testid='stException']").count() == 0

    # Every cell of the grid holds its panel: an image with its caption, or a named gap.
    cells = _cells(page)
    num_rows = 1 + max(r for r, _ in cells)
    num_columns = 1 + max(c for _, c in cells)
    assert num_rows == 2 and set(cells) == {
        (r, c) for r in range(num_rows) for c in range(num_columns)
    }
    texts = list(cells.values())
    assert cells[(0, 0)] == "Input: 224 x 224 px"
    assert any(t.startswith("ae_test: auto-encoder reconstruction") for t in texts), texts
    assert any(t.startswith("patchdiff_test: ") for t in texts), texts
    assert cells[(1, 0)].startswith("local_rf21: ")
    for (r, c), text in cells.items():
        has_image = page.locator(f".st-key-compare_cell_{r}_{c} img").count() == 1
        has_message = page.locator(f".st-key-compare_cell_{r}_{c} [data-testid='stAlert']").count()
        assert has_image or has_message, (r, c, text)
    patchdiff = next(c for (r, c), t in cells.items() if r == 1 and t.startswith("patchdiff_test"))

    # theta to 0 and K to its maximum: the maps are redrawn (a fragment rerun).
    for label, key in (("theta: density threshold", "Home"), ("K: density kernel", "End")):
        before = (_src(page, 1, 0), _src(page, 1, patchdiff))
        slider = (
            page.locator("[data-testid='stSlider']").filter(has_text=label).get_by_role("slider")
        )
        slider.scroll_into_view_if_needed()
        slider.focus()
        page.keyboard.press(key)
        expect(page.locator(f".st-key-compare_cell_1_{patchdiff} img").first).not_to_have_attribute(
            "src", before[1], timeout=60_000
        )
        settle(page)
        assert _src(page, 1, 0) != before[0]
        assert page.locator("[data-testid='stException']").count() == 0
    expect(page.get_by_text("K = 75, theta = 0.00", exact=False).first).to_be_visible()

    if os.environ.get("RAILSIGHT_SCREENSHOTS"):
        # Grow the viewport to the page's content: Streamlit scrolls inside its own container.
        height = page.evaluate(
            "() => document.querySelector('[data-testid=\"stMain\"]')?.scrollHeight || 1000"
        )
        page.set_viewport_size({"width": 1400, "height": int(min(max(height, 1000), 6000))})
        settle(page, 0.5)
        page.screenshot(path=str(Path(os.environ["RAILSIGHT_SCREENSHOTS"]) / "compare.png"))
        page.set_viewport_size({"width": 1400, "height": 1000})
        settle(page)

    # The swipe moves the split between input and reconstruction.
    swipe_image = page.locator(".st-key-compare_swipe_view img").first
    before = swipe_image.get_attribute("src")
    swipe = page.locator("[data-testid='stSlider']").filter(has_text="Swipe").get_by_role("slider")
    swipe.scroll_into_view_if_needed()
    swipe.focus()
    page.keyboard.press("Home")
    expect(swipe_image).not_to_have_attribute("src", before, timeout=60_000)
    settle(page)

    # The sheet: one PNG of the whole grid at the panels' size.
    with page.expect_download() as download:
        page.get_by_role("button", name="Download the sheet (PNG)").click()
    assert download.value.suggested_filename == "crop_compare.png"
    sheet = read_image(download.value.path())
    if os.environ.get("RAILSIGHT_SCREENSHOTS"):
        download.value.save_as(Path(os.environ["RAILSIGHT_SCREENSHOTS"]) / "compare_sheet.png")
    assert sheet.shape == (*sheet_shape(num_rows, num_columns, (224, 224)), 3)
    # The input panel is in the sheet unchanged, at the top left under its title strip.
    from core.compare import GAP_PX, HEADER_PX, TITLE_PX

    top, left = HEADER_PX + GAP_PX + TITLE_PX, GAP_PX
    np.testing.assert_array_equal(sheet[top : top + 224, left : left + 224], image)
