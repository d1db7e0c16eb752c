"""The Label page in a real browser (Debian Chromium via Playwright): label an image as a person.

Opens a folder, paints a rail stroke with the mouse, erases part of it with a second stroke,
saves with the keyboard shortcut, reloads the page and checks the mask on disk against the one
computed from the mouse path: the brush is a round-capped line of the brush width, and the canvas
(448 x 336 for the 224 x 168 image) maps canvas pixel (2j + 1, 2i + 1) onto image pixel (j, i).
The only tolerance is for anti-aliased stroke edges: pixels whose canvas sample lies within 1 px
of a stroke's edge may go either way; every other pixel must match exactly.

Uses the server and browser helpers of tests/app/browser.py; skipped without
/usr/bin/chromium. Needs a quiet machine: under load, rerun it alone.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from browser import CHROMIUM, open_tab, serve_app, settle

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]

SHAPE = (168, 224)  # image (H, W); the canvas is twice that
BRUSH_PX = 20  # the page's default brush size, canvas px
EDGE_TOLERANCE_PX = 1.0  # anti-aliased band either side of a stroke edge, canvas px


@pytest.fixture(scope="module")
def label_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """``streamlit run app.py`` with a data root holding folder ``set`` (two unlabelled images)."""
    from core.io.images import write_png

    work = tmp_path_factory.mktemp("label-browser")
    data_root = work / "data"
    rng = np.random.default_rng(0)
    for name in ("frame_a", "frame_b"):
        image = rng.integers(70, 150, size=(*SHAPE, 3), dtype=np.uint8)
        write_png(data_root / "set" / f"{name}.png", image)
    with serve_app(work, data_root) as url:
        yield url, data_root


@pytest.fixture(scope="module")
def page(label_server):
    with open_tab(timeout_ms=60_000) as tab:
        yield tab


def _distance_to_segment(points: np.ndarray, start: tuple, end: tuple) -> np.ndarray:
    """Euclidean distance of (..., 2) points to the segment start-end."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    t = np.clip(((points - a) @ (b - a)) / max(float((b - a) @ (b - a)), 1e-9), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[..., None] * (b - a)), axis=-1)


def _canvas_samples() -> np.ndarray:
    """(H, W, 2) canvas (x, y) of the centre of the canvas pixel each image pixel samples."""
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    # Image pixel (j, i) samples canvas pixel (floor((j + 0.5) * 2), ...) = (2j + 1, 2i + 1).
    return np.stack([2 * cols + 1 + 0.5, 2 * rows + 1 + 0.5], axis=-1)


def _drag(page, box: dict, start: tuple[int, int], end: tuple[int, int], steps: int = 12):
    """Drag the mouse from `start` to `end` (canvas px); returns the path's ends as drawn.

    The browser delivers whole-pixel mouse positions, and the canvas may sit at a fractional
    page offset (e.g. y = 603.75): the mouse goes to whole page pixels and the canvas
    coordinates it lands on are what the expected mask is computed from.
    """
    page_start = (round(box["x"] + start[0]), round(box["y"] + start[1]))
    page_end = (round(box["x"] + end[0]), round(box["y"] + end[1]))
    page.mouse.move(*page_start)
    page.mouse.down()
    for step in range(1, steps + 1):
        x = page_start[0] + round((page_end[0] - page_start[0]) * step / steps)
        y = page_start[1] + round((page_end[1] - page_start[1]) * step / steps)
        page.mouse.move(x, y)
    page.mouse.up()
    return (
        (page_start[0] - box["x"], page_start[1] - box["y"]),
        (page_end[0] - box["x"], page_end[1] - box["y"]),
    )


def _canvas_box(page) -> dict:
    """The canvas's box, once it is on screen (it is replaced after every applied drawing)."""
    from playwright.sync_api import Error as PlaywrightError

    for _attempt in range(5):
        settle(page)
        try:
            canvas = page.locator("canvas.upper-canvas").first
            canvas.scroll_into_view_if_needed()
            settle(page)
            box = canvas.bounding_box()
        except PlaywrightError:  # replaced while we looked at it
            continue
        if box is not None:
            return box
    raise AssertionError("the canvas did not settle")


def _rail_px(page) -> int:
    text = page.get_by_text("Rail mask", exact=False).filter(has_text=" px, obstacles").first
    return int(text.inner_text().split("Rail mask ")[1].split(" px")[0])


def _stroke(page, start, end, expect_change) -> tuple[tuple[float, float], tuple[float, float]]:
    """Draw one stroke on the canvas, again if it was lost while the canvas was loading."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    before = _rail_px(page)
    for _attempt in range(3):
        box = _canvas_box(page)
        assert round(box["width"]) == 2 * SHAPE[1] and round(box["height"]) == 2 * SHAPE[0]
        drawn = _drag(page, box, start, end)
        try:
            page.wait_for_function(
                """([before]) => [...document.querySelectorAll("[data-testid=stCaptionContainer]")]
                    .some(e => e.innerText.includes("Rail mask ")
                           && !e.innerText.includes("Rail mask " + before + " px"))""",
                arg=[before],
                timeout=15_000,
            )
            break
        except PlaywrightTimeout:
            continue
    settle(page)
    assert expect_change(before, _rail_px(page))
    return drawn


def test_label_an_image_by_mouse(label_server, page, tmp_path):
    try:
        _label_an_image(label_server, page)
    except BaseException:
        page.screenshot(path=str(tmp_path / "failure.png"), full_page=True)
        print(f"failure screenshot: {tmp_path / 'failure.png'}")
        raise


def _label_an_image(label_server, page) -> None:
    from playwright.sync_api import expect

    from core.io.images import read_mask

    url, data_root = label_server
    page.goto(url)  # the app's router first: a fresh server would serve /label as a bare script
    settle(page, 1.0)
    page.get_by_role("link", name="Label").click()
    settle(page, 1.0)
    assert page.get_by_text("Label rail masks and obstacles").is_visible()

    # Open the folder.
    page.locator("[data-testid='stMain'] [data-testid='stSelectbox']").first.click()
    page.get_by_role("option", name="set").click()
    settle(page, 1.0)
    page.wait_for_selector("canvas.upper-canvas")
    expect(page.get_by_text("0 of 2 images labelled")).to_be_visible()

    # Paint the rail: a horizontal stroke across the canvas, then erase a vertical bar through it.
    add = ((60, 170), (380, 170))
    erase = ((220, 110), (220, 240))
    add = _stroke(page, *add, expect_change=lambda before, after: after > before)
    page.get_by_text("Rail brush: erase", exact=True).click()
    settle(page)
    erase = _stroke(page, *erase, expect_change=lambda before, after: after < before)
    assert page.locator("[data-testid='stException']").count() == 0

    # Save with the keyboard shortcut (S), as a labeller would.
    page.get_by_text("Label rail masks and obstacles").click()  # focus the page, not a widget
    page.keyboard.press("s")
    expect(page.get_by_text("Saved frame_a", exact=False)).to_be_visible(timeout=30_000)
    settle(page)
    if os.environ.get("RAILSIGHT_SCREENSHOTS"):
        page.screenshot(path=str(Path(os.environ["RAILSIGHT_SCREENSHOTS"]) / "label.png"))

    # Reload: a new session; the list reads the saved status back from the folder.
    page.reload()
    settle(page, 1.0)
    page.locator("[data-testid='stMain'] [data-testid='stSelectbox']").first.click()
    page.get_by_role("option", name="set").click()
    settle(page, 1.0)
    expect(page.get_by_text("1 of 2 images labelled")).to_be_visible()

    # The mask on disk is the one the mouse drew.
    saved = read_mask(data_root / "set" / "frame_a_mask.png", expected_shape=SHAPE)
    samples = _canvas_samples()
    radius = BRUSH_PX / 2
    to_add = _distance_to_segment(samples, *add)
    to_erase = _distance_to_segment(samples, *erase)
    expected = (to_add <= radius) & ~(to_erase <= radius)
    near_edge = (np.abs(to_add - radius) <= EDGE_TOLERANCE_PX) | (
        np.abs(to_erase - radius) <= EDGE_TOLERANCE_PX
    )
    wrong = (saved.astype(bool) != expected) & ~near_edge
    assert not wrong.any(), f"{int(wrong.sum())} pixels differ away from stroke edges"
    differing_edge = int(((saved.astype(bool) != expected) & near_edge).sum())
    print(f"{int(expected.sum())} px painted; {differing_edge} edge px differ (anti-aliasing)")
    assert differing_edge <= 0.02 * int(expected.sum()), differing_edge
    assert expected.sum() > 1000  # a real stroke, with a real gap
    assert not saved[:, 110 - 4 : 110 + 4].any()  # the erased bar (image x 105..114)
    assert not (data_root / "set" / "frame_b_mask.png").exists()

    # The next image (the first unlabelled one after the reload): fill between clicked rails.
    # Checks that the canvas's point objects are read where the user clicked.
    expect(page.get_by_role("combobox", name="Image", exact=True)).to_have_value(
        "○ frame_b: no mask"
    )
    clicked = {"left": [], "right": []}
    for side, tool, points in (
        ("left", "Left rail: click points", [(100, 300), (180, 40)]),
        ("right", "Right rail: click points", [(350, 300), (260, 40)]),
    ):
        page.get_by_text(tool, exact=True).click()
        settle(page)
        for x, y in points:
            box = _canvas_box(page)
            at = (round(box["x"] + x), round(box["y"] + y))
            page.mouse.click(*at)
            clicked[side].append(((at[0] - box["x"]) / 2, (at[1] - box["y"]) / 2))  # image px
            count = len(clicked[side])
            expect(page.get_by_text(f"{count} on the {side} rail", exact=False)).to_be_visible()
    from core.mask_edit import fill_between_rails

    filled = fill_between_rails(
        np.zeros(SHAPE, np.uint8), np.array(clicked["left"]), np.array(clicked["right"])
    )
    settle(page)
    page.get_by_role("button", name="Fill between rails").click()
    # Wait for the caption rather than for one idle moment: on a loaded machine the rerun the
    # click triggers can start after settle() has already seen the app idle.
    expect(
        page.get_by_text(f"Rail mask {int(filled.sum())} px, obstacles", exact=False)
    ).to_be_visible(timeout=30_000)
    settle(page)
    assert _rail_px(page) == int(filled.sum())
