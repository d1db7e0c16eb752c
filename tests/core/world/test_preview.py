import numpy as np
import pytest

from core.world.preview import contact_sheet


def test_contact_sheet_size_and_labels():
    sheet = contact_sheet([0, 1, 2], columns=2, tile=(64, 36), frame_size=(480, 270))
    assert sheet.shape == (72, 128, 3) and sheet.dtype == np.uint8
    assert sheet[36:, 64:].max() == 0  # the unused fourth tile stays black
    assert sheet[:36, :64].std() > 5  # a rendered scene, not a blank tile
    assert (sheet[2:8, 2:8] == 255).any()  # the seed label in the corner


def test_contact_sheet_rejects_bad_layout():
    with pytest.raises(ValueError, match="columns"):
        contact_sheet([0], columns=0)
    with pytest.raises(ValueError, match="seed"):
        contact_sheet([])
