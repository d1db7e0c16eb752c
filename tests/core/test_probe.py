import numpy as np
import pytest

from core.data.folder import Sample
from core.probe import flat_patch_probe


class SaturationDetector:
    """Scores a pixel by its colour saturation: flat greys look like railway, colours do not."""

    def score_crops(self, images):
        x = images.astype(np.float32)
        return (x.max(axis=3) - x.min(axis=3)) / 255.0


def _crops(n=3, size=64):
    rail = np.zeros((size, size), np.uint8)
    rail[:, 16:48] = 1
    grey = np.full((size, size, 3), 128, np.uint8)
    samples = [Sample(f"c{i}", grey, rail, None, False, None) for i in range(n)]
    obstacle = Sample("f0", grey, rail, rail.copy(), True, (16, 0, 48, size))
    return [obstacle, *samples]


def test_probe_reports_each_colour_and_the_rail_level():
    result = flat_patch_probe(SaturationDetector(), _crops(), side=20, n_images=2)
    assert result["n_images"] == 2 and result["rail"] == 0.0  # the obstacle crop is skipped
    colours = result["colours"]
    assert colours["grey"] == 0.0 and colours["white"] == 0.0
    assert colours["red"] == pytest.approx((180 - 40) / 255, abs=1e-4)
    assert colours["blue"] > colours["brown"] > colours["grey"]


def test_probe_needs_a_clean_crop_big_enough():
    with pytest.raises(ValueError, match="no obstacle-free"):
        flat_patch_probe(SaturationDetector(), _crops()[:1])
    with pytest.raises(ValueError, match="square"):
        flat_patch_probe(SaturationDetector(), _crops(size=32), side=40)
