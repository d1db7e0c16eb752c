"""Start ``streamlit run app.py`` with stub weights, for the browser test (a separate process).

Usage: ``python tests/app/stub_server.py WEIGHTS_DIR -- <streamlit run arguments>``. Same as
``python -m streamlit run ...`` except that `core.io.weights.WEIGHTS_DIR` points at WEIGHTS_DIR and
missing core modules get the stand-ins of tests/app/stubs.py, as in the AppTest tests.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest


def main() -> None:
    weights_dir, separator, *streamlit_args = sys.argv[1:]
    assert separator == "--", "usage: stub_server.py WEIGHTS_DIR -- run app.py ..."
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import stubs

    import core.io.weights

    core.io.weights.WEIGHTS_DIR = Path(weights_dir)
    stubs.install_missing(pytest.MonkeyPatch())
    from streamlit.web import cli

    sys.argv = ["streamlit", *streamlit_args]
    sys.exit(cli.main())


if __name__ == "__main__":
    main()
