import json
import math

import numpy as np
import pytest

from core.__main__ import main
from core.data.folder import Sample, write_sample
from core.world.stats import (
    QUANTILES,
    REAL_FOOTAGE_QUANTILES,
    SHARP_FLOOR,
    STATISTICS,
    compare_ranges,
    crop_statistics,
    folder_quantiles,
)


def flat(value, shape=(16, 16)):
    return np.full((*shape, 3), value, np.uint8)


def test_flat_grey_is_neutral_flat_and_unsaturated():
    stats = crop_statistics(flat(90), np.ones((16, 16), np.uint8))
    assert set(stats) == set(STATISTICS)
    assert stats["lum"] == 90 and stats["iqr"] == 0
    assert stats["chrom_r"] == pytest.approx(1 / 3) and stats["chrom_b"] == pytest.approx(1 / 3)
    assert stats["sat"] == 0
    assert stats["sharp"] == SHARP_FLOOR  # no Laplacian energy at all
    assert stats["rail_frac"] == 1.0


def test_coloured_pixels_give_their_chromaticity_and_saturation():
    image = np.zeros((8, 8, 3), np.uint8)
    image[...] = (200, 100, 100)
    stats = crop_statistics(image, np.ones((8, 8), np.uint8))
    assert stats["chrom_r"] == pytest.approx(0.5) and stats["chrom_b"] == pytest.approx(0.25)
    assert stats["sat"] == pytest.approx(255 * (200 - 100) / 200, abs=1)  # HSV S = (max-min)/max


def test_iqr_and_median_of_two_grey_levels_only_count_rail_pixels():
    image = flat(250, (10, 10))
    image[:, :3] = 50
    image[:, 3:6] = 150
    mask = np.zeros((10, 10), np.uint8)
    mask[:, :6] = 1  # the 250 column block lies outside the rails
    stats = crop_statistics(image, mask)
    assert stats["iqr"] == pytest.approx(100.0)
    assert stats["lum"] == pytest.approx(100.0)
    assert stats["rail_frac"] == pytest.approx(0.6)


def test_checkerboard_laplacian_variance():
    # 1 px cells of 0 and 255: the 4-neighbour Laplacian is +-4 * 255 everywhere (reflected
    # borders keep the pattern), so its variance is 1020^2.
    board = ((np.indices((20, 20)).sum(axis=0) % 2) * 255).astype(np.uint8)
    image = np.repeat(board[..., None], 3, axis=2)
    stats = crop_statistics(image, np.ones((20, 20), np.uint8))
    assert stats["sharp"] == pytest.approx(math.log10(1020.0**2))


def test_rail_fraction_of_a_half_mask():
    mask = np.zeros((12, 12), np.uint8)
    mask[6:] = 255  # 0/255 masks count too
    assert crop_statistics(flat(40, (12, 12)), mask)["rail_frac"] == pytest.approx(0.5)


def test_empty_mask_and_bad_inputs_raise():
    with pytest.raises(ValueError, match="empty"):
        crop_statistics(flat(40), np.zeros((16, 16), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        crop_statistics(flat(40).astype(np.float32), np.ones((16, 16), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        crop_statistics(flat(40), np.ones((8, 16), np.uint8))


def test_compare_ranges_contains_only_when_both_ends_reach():
    real = {name: (1.0, 2.0, 3.0, 4.0, 5.0) for name in STATISTICS}
    wider = {name: (0.5, 2.0, 3.0, 4.0, 6.0) for name in STATISTICS}
    assert all(row.contains for row in compare_ranges(wider, real))
    short_top = dict(wider, sharp=(0.5, 2.0, 3.0, 4.0, 4.9))
    rows = {row.statistic: row for row in compare_ranges(short_top, real)}
    assert not rows["sharp"].contains and rows["lum"].contains
    assert rows["sharp"].world == (0.5, 4.9) and rows["sharp"].real == (1.0, 5.0)
    equal = compare_ranges(real, real)
    assert all(row.contains for row in equal)  # the ends may coincide
    with pytest.raises(ValueError, match="missing"):
        compare_ranges({"lum": (1.0, 2.0)}, real)


def test_real_quantiles_are_complete_and_ordered():
    assert set(REAL_FOOTAGE_QUANTILES) == set(STATISTICS)
    for values in REAL_FOOTAGE_QUANTILES.values():
        assert len(values) == len(QUANTILES) and list(values) == sorted(values)


def _tiny_folder(root):
    mask = np.zeros((16, 16), np.uint8)
    mask[:, 4:12] = 1
    for i, grey in enumerate((40, 80, 120)):
        write_sample(root, Sample(f"c{i}", flat(grey), mask, None, False, None))
    obstacle = np.zeros((16, 16), np.uint8)
    obstacle[5:9, 5:9] = 1
    write_sample(root, Sample("f0", flat(250), mask, obstacle, True, (5, 5, 9, 9)))
    write_sample(root, Sample("c9", flat(30), np.zeros((16, 16), np.uint8), None, False, None))


def test_folder_quantiles_use_clean_crops_with_rails_only(tmp_path):
    _tiny_folder(tmp_path)
    measured = folder_quantiles(tmp_path)
    assert measured.n == 3 and measured.skipped == 1
    np.testing.assert_allclose(measured.quantiles["lum"], np.percentile([40, 80, 120], QUANTILES))
    assert measured.quantiles["rail_frac"] == pytest.approx((0.5,) * 5)


def test_stats_command_prints_table_and_writes_json(tmp_path, capsys):
    _tiny_folder(tmp_path / "set")
    out = tmp_path / "stats.json"
    assert main(["data", "stats", "--data", str(tmp_path / "set"), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "contains" in printed and "rail_frac" in printed
    report = json.loads(out.read_text())
    assert report["n"] == 3 and report["quantiles"] == list(QUANTILES)
    assert set(report["ranges"]) == set(STATISTICS)
    # Flat grey crops have no contrast at all: the real iqr range cannot be inside theirs.
    assert report["ranges"]["iqr"]["contains"] is False
    assert report["all_contained"] is False
    assert report["real"]["lum"] == list(REAL_FOOTAGE_QUANTILES["lum"])
