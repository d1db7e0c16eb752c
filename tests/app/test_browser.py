"""The app driven in a real browser (Debian Chromium via Playwright), as a user would use it.

Starts ``streamlit run app.py`` on a free port, uploads a 1920x1080 JPEG and its rail mask, draws
a correction on the mask canvas, moves theta and checks that the overlay image changed, then opens
the Teach and Evaluate pages (running a small evaluation). A screenshot of every page goes to a
temporary folder, or to the folder RAILSIGHT_SCREENSHOTS names (set it to docs/screenshots to
refresh the ones in the docs), so a test run leaves the tracked tree alone. Skipped where
/usr/bin/chromium is missing.

The server uses the shipped weights when they exist (nicer screenshots) and untrained stub weights
otherwise (tests/app/stub_server.py), so the test does not wait for training.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from browser import CHROMIUM, open_tab, serve_app, settle
from stubs import png_bytes

SCREENSHOTS = Path(
    os.environ.get("RAILSIGHT_SCREENSHOTS")
    or Path(tempfile.gettempdir()) / "railsight-screenshots"
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    work = tmp_path_factory.mktemp("browser")
    data_root = work / "data"
    data_root.mkdir()
    with serve_app(work, data_root) as url:
        yield url


@pytest.fixture(scope="module")
def page(server: str):
    with open_tab() as tab:
        yield tab


def _screenshot(page, name: str) -> None:
    """Grow the viewport to the page's content, screenshot it, shrink back."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    height = page.evaluate(
        "() => document.querySelector('[data-testid=\"stMain\"]')?.scrollHeight || 1000"
    )
    page.set_viewport_size({"width": 1400, "height": int(min(max(height, 1000), 6000))})
    settle(page, 0.5)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"))
    page.set_viewport_size({"width": 1400, "height": 1000})


def _overlay_src(page) -> str:
    return page.locator(".st-key-detection_overlay img").first.get_attribute("src")


def _demo_frame() -> tuple[np.ndarray, np.ndarray]:
    """A 1920x1080 world frame with its exact rail mask (stand-in shapes if the world is absent)."""
    from stubs import fake_demo_frame

    try:
        from core.data.synth import make_demo_frame

        frame = make_demo_frame(5, with_obstacle=True)
    except ImportError:
        frame = fake_demo_frame(5)
    return frame.image, frame.rail_mask


@pytest.fixture(scope="module")
def demo_frame() -> Iterator[Future]:
    # Rendering a world frame takes seconds: do it while the server and the browser start.
    with ThreadPoolExecutor(max_workers=1) as pool:
        yield pool.submit(_demo_frame)


def _erase_stroke(page, box: dict) -> None:
    """Drag across the near track (90 % down the canvas, 35 % to 65 % across)."""
    page.mouse.move(box["x"] + box["width"] * 0.35, box["y"] + box["height"] * 0.9)
    page.mouse.down()
    for step in range(1, 11):
        x = box["x"] + box["width"] * (0.35 + 0.03 * step)
        page.mouse.move(x, box["y"] + box["height"] * 0.9, steps=2)
    page.mouse.up()


def test_user_journey(demo_frame, page, server, tmp_path):
    try:
        _user_journey(demo_frame, page, server, tmp_path)
    except BaseException:
        # Leave the evidence: what the page showed when the step failed.
        page.screenshot(path=str(tmp_path / "failure.png"))
        print(f"failure screenshot: {tmp_path / 'failure.png'}")
        raise


def _user_journey(demo_frame, page, server, tmp_path):
    started = time.monotonic()

    def mark(step: str) -> None:
        print(f"[{time.monotonic() - started:6.1f} s] {step}")

    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import expect

    page.goto(server)
    image, mask = demo_frame.result()
    jpeg = tmp_path / "frame.jpg"
    jpeg.write_bytes(png_bytes(image, "JPEG"))
    mask_png = tmp_path / "frame_mask.png"
    mask_png.write_bytes(png_bytes(mask * 255))

    settle(page)
    assert page.get_by_text("Detect obstacles on the track").is_visible()

    mark("upload")
    # Upload a full-HD JPEG and its rail mask.
    page.get_by_role("radiogroup", name="Image").get_by_text("Upload", exact=True).click()
    settle(page)
    page.locator("input[type='file']").first.set_input_files(str(jpeg))
    settle(page)
    page.get_by_text("Upload a mask", exact=True).click()
    settle(page)
    page.locator("input[type='file']").nth(1).set_input_files(str(mask_png))
    settle(page, 1.0)
    page.wait_for_selector(".st-key-detection_overlay img")
    assert page.locator("[data-testid='stException']").count() == 0

    mark("draw")
    # Draw a correction: an erase stroke across the near track, then apply it.
    page.get_by_text("Brush: erase", exact=True).click()
    settle(page)
    canvas = page.locator("canvas.upper-canvas").first
    canvas.scroll_into_view_if_needed()
    settle(page)
    for _attempt in range(2):  # a stroke drawn before the canvas finished loading is lost
        _erase_stroke(page, canvas.bounding_box())
        settle(page, 1.0)
        pending = page.get_by_text("Strokes drawn, not applied yet")
        try:
            pending.wait_for(timeout=10_000)
            break
        except PlaywrightTimeout:
            continue
    assert pending.is_visible()
    page.get_by_role("button", name="Apply correction").click()
    settle(page, 1.0)
    assert page.locator("[data-testid='stException']").count() == 0
    # Wait for the outcome, not a fixed time: the busy CI machine may start the rerun late.
    expect(page.get_by_role("button", name="Undo last correction")).to_be_enabled(timeout=60_000)
    settle(page)
    # The committed mask lost rail where the stroke went (near rows), and only there.
    with page.expect_download() as download:
        page.get_by_role("button", name="Download mask PNG").click()
    from core.io.images import read_mask

    corrected = read_mask(download.value.path())
    stroke_row = int(0.9 * mask.shape[0])
    assert corrected[stroke_row].sum() < 0.5 * mask[stroke_row].sum()
    assert (corrected[: mask.shape[0] // 2] == mask[: mask.shape[0] // 2]).all()

    mark("theta")
    # Move theta with the keyboard and see the overlay change.
    page.wait_for_selector(".st-key-detection_overlay img")
    _screenshot(page, "detect")  # at the card's default (K, theta)
    before = _overlay_src(page)
    theta = page.locator("[data-testid='stSlider']").filter(has_text="theta").get_by_role("slider")
    theta.scroll_into_view_if_needed()
    theta.focus()
    page.keyboard.press("Home")  # theta = 0: every rail pixel with any score is above it
    expect(page.locator(".st-key-detection_overlay img").first).not_to_have_attribute(
        "src", before, timeout=60_000
    )
    settle(page)
    after = _overlay_src(page)
    assert after != before
    assert "theta=0.0" in page.url or "theta=0" in page.url  # the setting went into the link
    # The overlay download is made on click, at the frame's full resolution.
    with page.expect_download() as download:
        page.get_by_role("button", name="Overlay PNG").click()
    from core.io.images import read_image

    assert read_image(download.value.path()).shape == image.shape

    mark("teach")
    # Teach: click a pixel on the image and see the receptive-field squares move.
    page.get_by_role("link", name="Teach the method").click()
    settle(page, 1.0)
    page.wait_for_selector("iframe[title*='streamlit_image_coordinates']")
    clicker = page.locator("iframe[title*='streamlit_image_coordinates']").first
    clicker.scroll_into_view_if_needed()
    settle(page)
    where = page.get_by_text("Click anywhere on the image to move it")
    before_click = where.inner_text()
    frame_box = clicker.bounding_box()
    page.mouse.click(
        frame_box["x"] + frame_box["width"] * 0.5, frame_box["y"] + frame_box["height"] * 0.8
    )
    expect(where).not_to_have_text(before_click, timeout=60_000)
    settle(page)
    assert page.locator("[data-testid='stException']").count() == 0
    _screenshot(page, "teach")

    mark("evaluate page")
    # Evaluate: run a small evaluation in the background process and see the results.
    page.get_by_role("link", name="Evaluate").click()
    settle(page, 1.0)
    mark("generate")
    # Generate a small FishyRails-style set from the world (a background `core data fishy`).
    page.get_by_text("Generate a dataset from the embedded world").click()
    settle(page)
    count = page.get_by_label("Obstacle crops")
    count.fill("4")
    count.press("Enter")
    settle(page)
    page.get_by_role("button", name="Generate", exact=True).click()
    field = page.get_by_label("Dataset folder", exact=False)
    page.wait_for_function(
        "() => [...document.querySelectorAll('input')].some(i => i.value === 'world-fishy-0-4')",
        timeout=120_000,
    )
    settle(page, 1.0)
    assert field.input_value() == "world-fishy-0-4"
    mark("evaluate")
    page.get_by_role("button", name="Evaluate").click()
    page.get_by_text("Results:", exact=False).wait_for(timeout=120_000)
    settle(page, 1.0)
    assert page.locator("[data-testid='stException']").count() == 0
    _screenshot(page, "evaluate")
    mark("done")
