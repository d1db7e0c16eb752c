"""Helpers of the browser tests: serve the app with ``streamlit run`` and open it in Chromium.

`serve_app` starts the server on a free port with its own data, runs and user-weights folders
(shipped weights when present, untrained stubs otherwise: tests/app/stub_server.py) and stops it
at the end; `open_tab` launches Debian Chromium through Playwright; `settle` waits until no
script or fragment runs.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from stubs import ROOT

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
IDLE = "[data-testid='stApp'][data-test-script-state='notRunning']"
CONNECTED = "[data-testid='stApp'][data-test-connection-state='CONNECTED']"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def has_shipped_weights() -> bool:
    from core.io.weights import list_weights

    return {"local_rf21", "railmask"} <= set(list_weights(include_user=False))


@contextlib.contextmanager
def serve_app(work: Path, data_root: Path) -> Iterator[str]:
    """``streamlit run app.py`` with `data_root`, runs in ``work/runs``, user weights in
    ``work/user_weights``; yields the base URL and stops the server afterwards."""
    port = free_port()
    streamlit_args = [
        "run",
        "app.py",
        "--server.headless",
        "true",
        "--server.address",
        "127.0.0.1",
        "--server.port",
        str(port),
        "--browser.gatherUsageStats",
        "false",
        # Other work may edit sources during the run; a reload mid-test would reset the session.
        "--server.fileWatcherType",
        "none",
        "--client.toolbarMode",
        "minimal",  # no developer "Deploy" menu in the screenshots
    ]
    if has_shipped_weights():
        command = [sys.executable, "-m", "streamlit", *streamlit_args]
    else:
        from stubs import write_stub_weights

        weights = write_stub_weights(work / "weights")
        stub = str(ROOT / "tests" / "app" / "stub_server.py")
        command = [sys.executable, stub, str(weights), "--", *streamlit_args]
    env = {
        **os.environ,
        "RAILSIGHT_DATA_ROOT": str(data_root),
        "RAILSIGHT_RUNS_DIR": str(work / "runs"),
        "RAILSIGHT_USER_WEIGHTS": str(work / "user_weights"),
        "OMP_NUM_THREADS": "2",
    }
    log_path = work / "server.log"
    with open(log_path, "wb") as log:
        process = subprocess.Popen(
            command, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT
        )
        try:
            url = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 60
            while True:
                try:
                    with urllib.request.urlopen(f"{url}/_stcore/health", timeout=2) as response:
                        if response.read() == b"ok":
                            break
                except OSError:
                    pass
                if process.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(log_path.read_text(errors="replace")[-3000:])
                time.sleep(0.3)
            yield url
        finally:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()


@contextlib.contextmanager
def open_tab(timeout_ms: int = 90_000) -> Iterator:
    """A Playwright page in Debian Chromium, 1400 x 1000."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        context = browser.new_context(viewport={"width": 1400, "height": 1000})
        tab = context.new_page()
        tab.set_default_timeout(timeout_ms)
        try:
            yield tab
        finally:
            context.close()
            browser.close()


def settle(page, pause_s: float = 0.4) -> None:
    """Wait until the app is connected and no script (or fragment) is running."""
    time.sleep(pause_s)  # let a just-triggered rerun start before waiting for it to end
    page.wait_for_selector(CONNECTED)
    page.wait_for_selector(IDLE)
    time.sleep(0.2)
    page.wait_for_selector(IDLE)
