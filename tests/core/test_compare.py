"""core.compare on tiny hand-made arrays: the plan, the grid, swipe, blink and the sheet."""

from __future__ import annotations

import io
from dataclasses import replace

import numpy as np
import pytest

from core import compare
from core.compare import GAP_PX, HEADER_PX, TITLE_PX, Panel


def _ae() -> dict:
    return {"model": "autoencoder"}


def _pd(autoencoder: str) -> dict:
    return {"model": "patchclass_k21", "autoencoder": autoencoder}


# ---------------------------------------------------------------------------------------------
# Plan


def test_plan_orders_shipped_names_first_and_reports_missing_and_unusable():
    cards = {
        "ae_test": _ae(),
        "patchdiff_orphan": _pd("ae_gone"),
        "ae_ssim": _ae(),
        "patchdiff_ssim": _pd("ae_ssim"),
        "local_rf21": {"model": "patchclass_k21", "receptive_field": 21},
    }
    plan = compare.plan_comparison(cards, "local_rf21")
    assert plan.local == "local_rf21"
    assert plan.autoencoders == ("ae_ssim", "ae_test")  # paper order, then the user's
    assert plan.patchdiffs == (("patchdiff_ssim", "ae_ssim"),)
    assert plan.missing == (
        "ae_mse",
        "ae_gan",
        "ae_gan_hist",
        "patchdiff_mse",
        "patchdiff_gan",
        "patchdiff_gan_hist",
    )
    assert [name for name, _ in plan.unusable] == ["patchdiff_orphan"]
    assert "ae_gone" in plan.unusable[0][1]
    assert plan.columns() == [("ae_ssim", "patchdiff_ssim"), ("ae_test", None)]
    assert plan.map_names == ("local_rf21", "patchdiff_ssim")
    assert plan.weight_names == ("local_rf21", "ae_ssim", "ae_test", "patchdiff_ssim")


def test_plan_without_any_global_weights_lists_all_eight_as_missing():
    plan = compare.plan_comparison({}, "local_rf21")
    assert plan.autoencoders == () and plan.patchdiffs == ()
    assert plan.missing == compare.EXPECTED_GLOBAL and len(plan.missing) == 8
    assert plan.columns() == []


def test_two_patchdiffs_on_one_autoencoder_get_a_column_each():
    cards = {"ae_x": _ae(), "pd_a": _pd("ae_x"), "pd_b": _pd("ae_x")}
    plan = compare.plan_comparison(cards, None)
    assert plan.columns() == [("ae_x", "pd_a"), (None, "pd_b")]


def test_a_failed_autoencoder_takes_its_patchdiffs_along():
    cards = {"ae_mse": _ae(), "ae_ssim": _ae(), "patchdiff_mse": _pd("ae_mse")}
    plan = compare.plan_comparison(cards, "local_rf21")
    less = plan.without({"ae_mse": "sha256 mismatch"})
    assert less.autoencoders == ("ae_ssim",) and less.patchdiffs == ()
    assert dict(less.unusable) == {
        "ae_mse": "sha256 mismatch",
        "patchdiff_mse": "its auto-encoder ae_mse could not be loaded",
    }
    assert plan.without({}) is plan
    assert plan.without({"local_rf21": "broken"}).local is None


# ---------------------------------------------------------------------------------------------
# Swipe and blink


def _pair(height: int = 4, width: int = 8) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((height, width, 3), np.uint8), np.full((height, width, 3), 200, np.uint8)


@pytest.mark.parametrize(("fraction", "split"), [(0.0, 0), (0.25, 2), (0.5, 4), (0.8, 6), (1.0, 8)])
def test_swipe_splits_at_the_rounded_column(fraction, split):
    image, rebuilt = _pair()
    out = compare.swipe(image, rebuilt, fraction)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert (out[:, :split] == 0).all()  # the input, left
    assert (out[:, split:] == 200).all()  # the reconstruction, right


def test_swipe_divider_is_centred_on_the_split_and_absent_at_the_edges():
    image, rebuilt = _pair()
    out = compare.swipe(image, rebuilt, 0.5, divider_px=2)
    assert (out[:, 3:5] == 255).all()  # columns split - 1 and split
    assert (out[:, :3] == 0).all() and (out[:, 5:] == 200).all()
    for fraction in (0.0, 1.0):
        assert (compare.swipe(image, rebuilt, fraction, divider_px=2) != 255).all()


def test_swipe_refuses_bad_input():
    image, rebuilt = _pair()
    with pytest.raises(ValueError, match="fraction"):
        compare.swipe(image, rebuilt, 1.5)
    with pytest.raises(ValueError, match="shapes differ"):
        compare.swipe(image, rebuilt[:, :4], 0.5)


def test_blink_gif_alternates_the_two_images_forever():
    from PIL import Image

    image, rebuilt = _pair()
    image[:, :3] = (255, 0, 0)
    gif = Image.open(io.BytesIO(compare.blink_gif(image, rebuilt, period_ms=300)))
    assert gif.format == "GIF" and gif.n_frames == 2 and gif.info["loop"] == 0
    assert gif.info["duration"] == 300
    frames = []
    for index in range(2):
        gif.seek(index)
        frames.append(np.asarray(gif.convert("RGB")))
    # Three colours in all: the palette holds them exactly.
    np.testing.assert_array_equal(frames[0], image)
    np.testing.assert_array_equal(frames[1], rebuilt)


# ---------------------------------------------------------------------------------------------
# The grid


def _blob_map(shape=(32, 48), box=(20, 10, 30, 20)) -> np.ndarray:
    left, top, right, bottom = box
    values = np.zeros(shape, np.float32)
    values[top:bottom, left:right] = 1.0
    return values


def _grid() -> tuple[compare.Comparison, np.ndarray]:
    image = np.full((32, 48, 3), 90, np.uint8)
    mask = np.ones((32, 48), np.uint8)
    plan = compare.plan_comparison(
        {"ae_mse": _ae(), "ae_ssim": _ae(), "patchdiff_mse": _pd("ae_mse")}, "local_rf21"
    )
    reconstructions = {"ae_mse": np.full_like(image, 100), "ae_ssim": np.full_like(image, 110)}
    maps = {"local_rf21": np.zeros((32, 48), np.float32), "patchdiff_mse": _blob_map()}
    views = compare.build_comparison(image, mask, plan, reconstructions, maps, 3, 0.5)
    return views, image


def test_build_comparison_lays_out_input_reconstructions_and_maps():
    views, image = _grid()
    assert views.grid_shape == (2, 3)
    top, bottom = views.rows
    assert [(p.title, p.kind) for p in top] == [
        ("Input", "input"),
        ("ae_mse", "reconstruction"),
        ("ae_ssim", "reconstruction"),
    ]
    assert [(p.title, p.kind) for p in bottom] == [
        ("local_rf21", "map"),
        ("patchdiff_mse", "map"),
        ("patchdiff_ssim", "placeholder"),  # under ae_ssim: its PatchDiff is not trained yet
    ]
    assert bottom[2].image is None and "not installed" in bottom[2].subtitle
    for panel in (*top, *bottom[:2]):
        assert panel.image.shape == image.shape and panel.image.dtype == np.uint8
    np.testing.assert_array_equal(top[0].image, image)
    np.testing.assert_array_equal(top[1].image, 100)
    # Localised at the shared (K, θ): the blob is found, the empty local map is not.
    found = views.localisations["patchdiff_mse"]
    assert found.found and found.density_kernel == 3 and found.threshold == 0.5
    assert found.centroid_xy == (24, 14)
    assert not views.localisations["local_rf21"].found
    assert top[1].subtitle == compare.reconstruction_subtitle("MSE AE", image, top[1].image)
    assert bottom[1].subtitle == "1 region, peak 1.00"
    assert bottom[0].subtitle == "nothing above theta (peak 0.00)"
    # The detection is drawn: the yellow region box runs along the blob's edge.
    from core.viz import REGION_COLOUR

    assert tuple(bottom[1].image[10, 25]) == REGION_COLOUR
    assert list(views.localisations) == ["local_rf21", "patchdiff_mse"]
    table = views.summary()
    assert [row["detector"] for row in table] == ["local_rf21", "patchdiff_mse"]
    assert [row["method"] for row in table] == ["local", "PatchDiff on the MSE AE"]
    assert [row["found"] for row in table] == [False, True]


def test_one_theta_localises_every_map():
    image = np.zeros((32, 48, 3), np.uint8)
    plan = compare.plan_comparison({"ae_mse": _ae(), "patchdiff_mse": _pd("ae_mse")}, "local")
    maps = {"local": 0.75 * _blob_map(), "patchdiff_mse": _blob_map()}

    def found(threshold: float) -> dict[str, bool]:
        views = compare.build_comparison(
            image, np.ones((32, 48), np.uint8), plan, {"ae_mse": image}, maps, 3, threshold
        )
        return {name: loc.found for name, loc in views.localisations.items()}

    assert found(0.5) == {"local": True, "patchdiff_mse": True}
    # The comparison is strict: a peak density of exactly theta is no detection.
    assert found(0.75) == {"local": False, "patchdiff_mse": True}
    assert found(0.99) == {"local": False, "patchdiff_mse": True}
    mask = np.ones((32, 48), np.uint8)
    no_local = replace(plan, local=None)
    views = compare.build_comparison(image, mask, no_local, {"ae_mse": image}, maps, 3, 0.5)
    assert views.rows[1][0].kind == "placeholder"  # no local weights: an empty cell, no crash


def test_build_comparison_refuses_maps_of_another_size():
    image, mask = np.zeros((8, 8, 3), np.uint8), np.ones((8, 8), np.uint8)
    plan = compare.plan_comparison({}, "local")
    with pytest.raises(ValueError, match="anomaly map of local"):
        compare.build_comparison(image, mask, plan, {}, {"local": np.zeros((4, 4))}, 3, 0.5)
    with pytest.raises(ValueError, match="no anomaly map given"):
        compare.build_comparison(image, mask, plan, {}, {}, 3, 0.5)


# ---------------------------------------------------------------------------------------------
# The sheet


def test_sheet_is_the_panel_grid_with_a_title_strip_per_panel():
    views, image = _grid()
    out = compare.sheet(views.rows, header="frame.png: K = 3, theta = 0.50")
    rows, columns = views.grid_shape
    assert out.shape == (*compare.sheet_shape(rows, columns, (32, 48)), 3)
    assert out.shape == (HEADER_PX + 2 * (TITLE_PX + 32) + 3 * GAP_PX, 3 * 48 + 4 * GAP_PX, 3)
    assert out.dtype == np.uint8
    # Each panel sits exactly where the docstring says.
    for r, row in enumerate(views.rows):
        for c, panel in enumerate(row):
            y = HEADER_PX + GAP_PX + r * (TITLE_PX + 32 + GAP_PX) + TITLE_PX
            x = GAP_PX + c * (48 + GAP_PX)
            cell = out[y : y + 32, x : x + 48]
            if panel.image is not None:
                np.testing.assert_array_equal(cell, panel.image)
            else:
                assert (cell != 255).any(axis=2).mean() > 0.8  # a grey cell, with its message
    # Labels are drawn: every title strip and the header hold dark text on white.
    for r in range(rows):
        for c in range(columns):
            y = HEADER_PX + GAP_PX + r * (TITLE_PX + 32 + GAP_PX)
            x = GAP_PX + c * (48 + GAP_PX)
            strip = out[y : y + TITLE_PX, x : x + 48]
            assert (strip < 128).all(axis=2).any(), (r, c)
    assert (out[:HEADER_PX] < 128).all(axis=2).any()
    # Different titles give different strips; no header gives a shorter sheet.
    first = out[HEADER_PX + GAP_PX : HEADER_PX + GAP_PX + TITLE_PX, GAP_PX : GAP_PX + 48]
    second = out[
        HEADER_PX + GAP_PX : HEADER_PX + GAP_PX + TITLE_PX, 2 * GAP_PX + 48 : 2 * GAP_PX + 96
    ]
    assert not np.array_equal(first, second)
    bare = compare.sheet(views.rows)
    assert bare.shape[0] == out.shape[0] - HEADER_PX
    np.testing.assert_array_equal(bare, out[HEADER_PX:])  # the same grid, less the header


def test_sheet_png_decodes_to_the_sheet():
    from core.io.images import read_image

    views, _ = _grid()
    decoded = read_image(compare.sheet_png(views.rows, "x"))
    np.testing.assert_array_equal(decoded, compare.sheet(views.rows, "x"))


def test_sheet_refuses_mixed_shapes_and_ragged_grids():
    small = Panel("a", "", "input", np.zeros((4, 4, 3), np.uint8))
    large = Panel("b", "", "input", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ValueError, match="one"):
        compare.sheet([[small, large]])
    with pytest.raises(ValueError, match="equal length"):
        compare.sheet([[small, small], [small]])
    with pytest.raises(ValueError, match="equal length"):
        compare.sheet([])


def test_long_titles_are_cut_to_the_panel_width():
    long = Panel("a" * 200, "b" * 200, "input", np.zeros((16, 40, 3), np.uint8))
    out = compare.sheet([[long]])
    assert out.shape == (*compare.sheet_shape(1, 1, (16, 40), has_header=False), 3)
    assert (out[:, 40 + GAP_PX :] == 255).all()  # nothing spilled into the right margin


# ---------------------------------------------------------------------------------------------
# Frames and networks


def test_frames_are_compared_on_a_crop_along_the_track():
    assert not compare.needs_crop((512, 300, 3)) and compare.needs_crop((1080, 1920, 3))
    image = np.zeros((600, 800, 3), np.uint8)
    image[:, 400:] = 255
    mask = np.zeros((600, 800), np.uint8)
    mask[:, 300:500] = 1
    crop, crop_mask = compare.cut_pair(image, mask, (300, 100, 500, 300), side_px=100)
    assert crop.shape == (100, 100, 3) and crop_mask.shape == (100, 100)
    assert (crop[:, :50] == 0).all() and (crop[:, 50:] == 255).all()
    assert crop_mask.dtype == np.uint8 and (crop_mask == 1).all()


@pytest.fixture
def patchdiff_weights():
    """Untrained auto-encoder and PatchDiff under test-only names in the user weights folder."""
    import torch

    from core.io.weights import save_weights, user_weights_dir
    from core.models import create_model

    torch.manual_seed(0)
    folder = user_weights_dir()
    save_weights(create_model("autoencoder").eval(), _ae(), folder / "ae_test.safetensors")
    patchdiff = create_model("patchclass_k21", in_channels=6).eval()
    card = {**_pd("ae_test"), "localise": {"density_kernel": 11, "threshold": 0.5}}
    save_weights(patchdiff, card, folder / "patchdiff_test.safetensors")
    return "ae_test", "patchdiff_test"


def test_patchdiff_map_on_a_given_reconstruction_equals_scoring(patchdiff_weights):
    from core.detect.reconstruction import detector_from_weights, load_autoencoder

    autoencoder_name, patchdiff_name = patchdiff_weights
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, size=(64, 96, 3), dtype=np.uint8)
    detector = detector_from_weights(patchdiff_name)
    scored = detector.score(image, np.ones((64, 96), np.uint8))
    rebuilt = compare.reconstruct_image(load_autoencoder(autoencoder_name).model, image)
    assert rebuilt.shape == image.shape and rebuilt.dtype == np.uint8
    np.testing.assert_array_equal(rebuilt, scored.reconstruction)
    values = compare.patchdiff_map(detector, image, rebuilt)
    assert values.shape == (64, 96) and values.dtype == np.float32
    np.testing.assert_array_equal(values, scored.anomaly_map)
    with pytest.raises(ValueError, match="not a PatchDiff"):
        compare.patchdiff_map(object(), image, rebuilt)


def test_a_reconstruction_caption_states_its_error_and_the_flat_colour_bar():
    image = np.zeros((4, 4, 3), np.uint8)
    image[:2] = 200  # half 200, half 0: the flat field (mean 100) is 100 off everywhere
    assert compare.reconstruction_subtitle("MSE AE", image, image) == (
        "MSE AE reconstruction, error 0.000 (flat colour 0.392)"
    )
    dark = np.zeros_like(image)  # off by 200 on half the pixels: 100 / 255 on average
    assert compare.reconstruction_subtitle("GAN AE", image, dark) == (
        "GAN AE reconstruction, error 0.392 (flat colour 0.392)"
    )
