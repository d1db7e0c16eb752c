"""Suite-wide isolation: user-made weights go to a temporary folder, never the checkout's runs/."""

import pytest


@pytest.fixture(autouse=True)
def _user_weights_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("RAILSIGHT_USER_WEIGHTS", str(tmp_path_factory.mktemp("user_weights")))
