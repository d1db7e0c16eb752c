"""Fixtures for the app tests: stub weights in a temp folder, clean caches, temp data roots.

The app reads shipped weights from `core.io.weights.WEIGHTS_DIR`; AppTest runs the scripts in this
process, so pointing that module constant at a temp folder of untrained networks (`stubs`) is
enough. Streamlit's caches live for the process, so every test starts and ends with them empty.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from stubs import ROOT, install_missing, use_fast_world, write_stub_weights

# ---------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="session")
def stub_weights_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_stub_weights(tmp_path_factory.mktemp("weights"))


@pytest.fixture
def real_world_env(monkeypatch: pytest.MonkeyPatch, stub_weights_dir: Path, tmp_path: Path) -> Path:
    """Run app scripts from the repo root with stub weights, temp data/runs roots, fresh caches."""
    import streamlit as st
    import torch

    import core.io.weights

    torch.set_num_threads(1)
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(core.io.weights, "WEIGHTS_DIR", stub_weights_dir)
    data_root = tmp_path / "data"
    data_root.mkdir()
    monkeypatch.setenv("RAILSIGHT_DATA_ROOT", str(data_root))
    monkeypatch.setenv("RAILSIGHT_RUNS_DIR", str(tmp_path / "runs"))
    install_missing(monkeypatch)
    st.cache_data.clear()
    st.cache_resource.clear()
    yield data_root
    st.cache_data.clear()
    st.cache_resource.clear()


@pytest.fixture
def app_env(real_world_env: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """`real_world_env` with instant stand-in samples instead of rendered world scenes."""
    use_fast_world(monkeypatch)
    return real_world_env
