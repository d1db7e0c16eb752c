"""The robustness battery: every corruption does what its name says; the reports add up."""

import cv2
import numpy as np
import pytest
from scipy import ndimage

from core.data.folder import Sample, write_sample
from core.evaluate import evaluate_folder, pick_setting
from core.io.images import ImageError, write_png
from core.robustness import (
    CORRUPTION_NAMES,
    CORRUPTIONS,
    LOCAL_KEYS,
    corruption_rng,
    format_table,
    railmask_report,
    robust_setting,
    robustness_report,
    select_corruptions,
    spread_indices,
)

BY_NAME = {c.name: c for c in CORRUPTIONS}
RANDOM = ("low_light", "noise", "rain")


def textured(size=96, seed=0):
    """Colour ramps (50..130 per channel) with grain: room to brighten, structure to blur."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / (size - 1)
    base = np.stack([50 + 80 * x, 50 + 80 * y, 50 + 80 * (1 - x)], axis=-1)
    grain = rng.normal(0, 15, (size, size, 1)) + rng.normal(0, 5, (size, size, 3))
    return np.clip(base + grain, 0, 255).round().astype(np.uint8)


def flat(value, size=64):
    return np.full((size, size, 3), value, np.uint8)


def run(name, image, seed=0):
    return BY_NAME[name](image, corruption_rng(seed, name, 0))


def hsv(image):
    return cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV)


def sharpness(image):
    grey = image.astype(np.float64).mean(axis=2)
    return float(cv2.Laplacian(grey, cv2.CV_64F).var())


def channel_means(image):
    return image.reshape(-1, 3).astype(np.float64).mean(axis=0)


# -- every corruption: contract ------------------------------------------------------------------


def test_the_battery_has_what_the_issue_asks_for():
    casts = [n for n in CORRUPTION_NAMES if n.startswith("wb_")]
    directions = {n.split("_")[1] for n in casts}
    assert len(directions) >= 6 and len(casts) == 2 * len(directions)
    for name in ("none", "hue_plus30", "greyscale", "saturation_down", "saturation_up"):
        assert name in CORRUPTION_NAMES
    for name in ("gamma_bright", "gamma_dark", "exposure_down", "exposure_up", "haze"):
        assert name in CORRUPTION_NAMES
    for name in ("low_light", "jpeg_q20", "jpeg_q40", "gaussian_blur", "motion_blur_vertical"):
        assert name in CORRUPTION_NAMES
    for name in ("downup_2x", "downup_3x", "vignette", "rain"):
        assert name in CORRUPTION_NAMES
    assert CORRUPTION_NAMES[0] == "none" and len(set(CORRUPTION_NAMES)) == len(CORRUPTIONS)
    assert all("," not in n and c.description for n, c in BY_NAME.items())


def test_the_issue_cast_is_exactly_0_9_1_1_0_95():
    out = run("wb_green_mild", flat(100))
    assert out[0, 0].tolist() == [90, 110, 95]


@pytest.mark.parametrize("name", CORRUPTION_NAMES)
@pytest.mark.parametrize("shape", [(96, 96), (65, 97)])
def test_shape_dtype_range_and_input_untouched(name, shape):
    image = textured(max(shape))[: shape[0], : shape[1]]
    before = image.copy()
    out = run(name, image)
    assert out.shape == image.shape and out.dtype == np.uint8  # uint8 also bounds it to 0..255
    assert np.array_equal(image, before)


@pytest.mark.parametrize("name", CORRUPTION_NAMES)
def test_deterministic_given_the_seed(name):
    image = textured()
    assert run(name, image, seed=3).tobytes() == run(name, image, seed=3).tobytes()
    if name in RANDOM:
        assert run(name, image, seed=3).tobytes() != run(name, image, seed=4).tobytes()


@pytest.mark.parametrize("name", CORRUPTION_NAMES)
def test_changes_the_image_unless_none(name):
    image = textured()
    changed = not np.array_equal(run(name, image), image)
    assert changed == (name != "none")


def test_a_bad_image_is_refused():
    with pytest.raises(ValueError, match="uint8"):
        run("greyscale", textured().astype(np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        run("greyscale", np.zeros((8, 8), np.uint8))


# -- every corruption: the intended change, measured ---------------------------------------------


def red_over_blue(image):
    r, _, b = channel_means(image)
    return r / b


def green_over_rest(image):
    r, g, b = channel_means(image)
    return g / (r + b)


def red_over_rest(image):
    r, g, b = channel_means(image)
    return r / (g + b)


def blue_over_rest(image):
    r, g, b = channel_means(image)
    return b / (r + g)


# direction -> (statistic, +1 if the cast raises it, -1 if it lowers it)
CAST_DIRECTIONS = {
    "amber": (red_over_blue, +1),
    "blue": (red_over_blue, -1),
    "green": (green_over_rest, +1),
    "magenta": (green_over_rest, -1),
    "cyan": (red_over_rest, -1),
    "yellow": (blue_over_rest, -1),
}


@pytest.mark.parametrize("direction", sorted(CAST_DIRECTIONS))
def test_white_balance_moves_the_colour_its_way_and_strong_moves_further(direction):
    statistic, sign = CAST_DIRECTIONS[direction]
    image = textured()
    base = statistic(image)
    mild = statistic(run(f"wb_{direction}_mild", image))
    strong = statistic(run(f"wb_{direction}_strong", image))
    assert sign * (mild - base) > 0.03 * base
    assert sign * (strong - mild) > 0.03 * base


def test_every_cast_direction_is_checked():
    casts = {n.split("_")[1] for n in CORRUPTION_NAMES if n.startswith("wb_")}
    assert casts == set(CAST_DIRECTIONS)


@pytest.mark.parametrize("name, degrees", [("hue_plus30", 30.0), ("hue_minus30", -30.0)])
def test_hue_rotation_turns_the_hue_and_keeps_the_value(name, degrees):
    image = textured()
    out = run(name, image)
    before, after = hsv(image), hsv(out)
    coloured = (before[..., 1] > 0.25) & (before[..., 2] > 0.2)
    assert coloured.mean() > 0.3
    turn = (after[..., 0] - before[..., 0] + 180.0) % 360.0 - 180.0
    assert np.median(turn[coloured]) == pytest.approx(degrees, abs=3.0)
    value_change = np.abs(out.max(axis=2).astype(int) - image.max(axis=2).astype(int))
    assert value_change.max() <= 1


def test_greyscale_gives_equal_channels_at_the_luma():
    image = textured()
    out = run("greyscale", image)
    assert np.array_equal(out[..., 0], out[..., 1]) and np.array_equal(out[..., 1], out[..., 2])
    luma = image.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    assert np.abs(out[..., 0] - luma).max() <= 1.0


def test_saturation_down_and_up():
    image = textured()
    s = hsv(image)[..., 1].mean()
    assert hsv(run("saturation_down", image))[..., 1].mean() < 0.6 * s
    assert hsv(run("saturation_up", image))[..., 1].mean() > 1.4 * s


def test_gamma_lifts_or_darkens_mid_tones_and_keeps_black_and_white():
    image = textured()
    image[0, 0], image[0, 1] = 0, 255
    bright, dark = run("gamma_bright", image), run("gamma_dark", image)
    assert bright.mean() > image.mean() + 20 and dark.mean() < image.mean() - 20
    for out in (bright, dark):
        assert out[0, 0].tolist() == [0, 0, 0] and out[0, 1].tolist() == [255, 255, 255]


def test_exposure_scales_the_signal_and_over_exposure_clips():
    image = textured()
    assert run("exposure_down", image).mean() == pytest.approx(0.6 * image.mean(), rel=0.02)
    up = run("exposure_up", image)
    assert up.mean() > 1.3 * image.mean()
    assert (up == 255).mean() > (image == 255).mean()


def test_haze_lifts_the_dark_level_and_lowers_contrast():
    image = textured()
    out = run("haze", image)
    assert np.percentile(out, 1) > np.percentile(image, 1) + 20
    assert out.astype(float).std() < 0.75 * image.astype(float).std()


def test_low_light_darkens_and_adds_noise():
    out = run("low_light", flat(128))
    assert out.mean() == pytest.approx(0.3 * 128, abs=2.0)
    assert out.astype(float).std() > 2.0  # the flat input has none
    assert run("low_light", textured()).mean() < 0.4 * textured().mean()


def test_noise_has_the_stated_sigma():
    out = run("noise", flat(128)).astype(float)
    assert out.std() == pytest.approx(8.0, rel=0.2) and out.mean() == pytest.approx(128, abs=1)


def test_jpeg_changes_the_bytes_and_lower_quality_changes_more():
    image = textured()
    error = {q: np.abs(run(f"jpeg_q{q}", image).astype(int) - image).mean() for q in (20, 40)}
    assert error[40] > 0 and error[20] > error[40]


@pytest.mark.parametrize("name", ["gaussian_blur", "downup_2x", "downup_3x"])
def test_blur_and_down_up_sampling_lower_the_laplacian_variance(name):
    image = textured()
    assert sharpness(run(name, image)) < 0.5 * sharpness(image)


def test_down_up_3x_loses_more_than_2x():
    image = textured()
    assert sharpness(run("downup_3x", image)) < sharpness(run("downup_2x", image))


def test_vertical_motion_blur_smooths_vertical_gradients_more():
    image = textured().astype(float)
    out = run("motion_blur_vertical", image.astype(np.uint8)).astype(float)

    def energy(a, axis):
        return float((np.diff(a, axis=axis) ** 2).mean())

    vertical = energy(out, 0) / energy(image, 0)  # along the rows: differences down a column
    horizontal = energy(out, 1) / energy(image, 1)
    assert vertical < 0.3 and vertical < 0.5 * horizontal


def test_vignette_darkens_the_corners_not_the_centre():
    image = flat(160, size=96)
    out = run("vignette", image).astype(float)
    corners = np.mean([out[:6, :6].mean(), out[:6, -6:].mean(), out[-6:, :6].mean()])
    assert corners < 0.6 * 160
    assert out[44:52, 44:52].mean() > 0.97 * 160


def test_rain_adds_bright_thin_slanted_streaks():
    image = flat(50, size=128)
    out = run("rain", image)
    change = out.astype(int) - image
    assert change.min() >= 0  # streaks only brighten a dark image
    wet = change.max(axis=2) > 3
    assert 0.005 < wet.mean() < 0.15
    labels, n = ndimage.label(wet, structure=np.ones((3, 3)))
    assert n >= 5
    boxes = ndimage.find_objects(labels)
    tall = [(b[0].stop - b[0].start) / (b[1].stop - b[1].start) for b in boxes]
    assert np.median(tall) > 2.0  # thin and near vertical, not blobs


CHECKED = {
    "none",
    "greyscale",
    "saturation_down",
    "saturation_up",
    "gamma_bright",
    "gamma_dark",
    "exposure_down",
    "exposure_up",
    "haze",
    "low_light",
    "noise",
    "jpeg_q20",
    "jpeg_q40",
    "gaussian_blur",
    "motion_blur_vertical",
    "downup_2x",
    "downup_3x",
    "vignette",
    "rain",
    "hue_plus30",
    "hue_minus30",
}


def test_every_corruption_has_a_measured_check_above():
    unchecked = {n for n in CORRUPTION_NAMES if not n.startswith("wb_")} - CHECKED
    assert not unchecked, f"add a test of the intended effect for {sorted(unchecked)}"


# -- selection and seeding -------------------------------------------------------------------------


def test_select_keeps_the_battery_order_and_rejects_unknown_names():
    chosen = select_corruptions(["jpeg_q20", "none", " greyscale "])
    assert [c.name for c in chosen] == ["none", "greyscale", "jpeg_q20"]
    assert select_corruptions(None) == CORRUPTIONS
    with pytest.raises(ValueError, match="unknown corruption.*fog.*known: none"):
        select_corruptions(["none", "fog"])


def test_corruption_rng_depends_on_seed_name_and_index_only():
    def draw(*key):
        return corruption_rng(*key).integers(0, 2**62)

    assert draw(1, "noise", 5) == draw(1, "noise", 5)
    keys = [(1, "noise", 5), (2, "noise", 5), (1, "rain", 5), (1, "noise", 6)]
    assert len({draw(*key) for key in keys}) == 4


def test_spread_indices():
    assert spread_indices(5, None) == [0, 1, 2, 3, 4] and spread_indices(3, 10) == [0, 1, 2]
    assert spread_indices(10, 2) == [0, 9] and spread_indices(9, 3) == [0, 4, 8]
    with pytest.raises(ValueError, match="limit"):
        spread_indices(10, 0)


# -- the detector report --------------------------------------------------------------------------

SIZE = 48
GREY, RED, MAGENTA = (120, 120, 120), (220, 30, 30), (200, 60, 200)


class SaturationScores:
    """P("not railway") = (max - min channel) / 255: grey is railway, colour is not."""

    card = {"localise": {"density_kernel": 3, "threshold": 0.5}}
    name = "saturation"

    def __init__(self):
        self.calls = 0

    def score_sample(self, sample):
        self.calls += 1
        x = sample.image.astype(np.float32)
        return (x.max(axis=2) - x.min(axis=2)) / 255.0, None


def write_crops(root, patch_colour, obstacle_colour):
    """3 grey clean crops (c0 with a coloured patch on the rail), 2 with a coloured obstacle."""
    rail = np.zeros((SIZE, SIZE), np.uint8)
    rail[:, 12:36] = 1
    for i in range(3):
        image = np.full((SIZE, SIZE, 3), GREY, np.uint8)
        if i == 0:
            image[20:26, 20:26] = patch_colour
        write_sample(root, Sample(f"c{i}", image, rail, None, False, None))
    for i in range(2):
        image = np.full((SIZE, SIZE, 3), GREY, np.uint8)
        obstacle = np.zeros((SIZE, SIZE), np.uint8)
        obstacle[10 + 20 * i : 18 + 20 * i, 16:26] = 1
        image[obstacle == 1] = obstacle_colour
        write_sample(root, Sample(f"f{i}", image, rail, obstacle, True, None))
    return root


@pytest.fixture(scope="module")
def crops(tmp_path_factory):
    """The magenta patch is a false alarm at the default K_d = 3, θ = 0.5; the obstacles are red."""
    return write_crops(tmp_path_factory.mktemp("crops"), MAGENTA, RED)


RAIL_PIXELS = 3 * SIZE * 24  # rail pixels of the three clean crops
PATCH_PIXELS = 36


def test_report_schema_and_ranges(crops):
    detector = SaturationScores()
    # a small (K_d, θ) grid keeps 33 evaluations quick; the default setting is added to it
    report = robustness_report(detector, crops, kernels=(3, 5), thresholds=(0.25, 0.75))
    assert report["weights"] == "saturation" and report["data"] == str(crops)
    assert list(report["corruptions"]) == list(CORRUPTION_NAMES)
    assert (report["k"], report["theta"], report["n"]) == (3, 0.5, 5)
    for name, entry in report["corruptions"].items():
        for key in LOCAL_KEYS:
            value = entry[key]
            assert value is None or 0.0 <= value <= 1.0, (name, key, value)
        assert (entry["n"], entry["n_pos"], entry["n_clean"]) == (5, 2, 3)
        assert entry["clean_flagged"] in (0.0, 1 / 3, 2 / 3, 1.0)
        grid = entry["f1_grid"]  # the requested grid, for choosing a setting across corruptions
        assert (grid["kernels"], grid["thresholds"]) == ([3, 5], [0.25, 0.75])
        assert np.shape(grid["f1"]) == np.shape(grid["clean_flagged"]) == (2, 2)
    assert detector.calls == 5 * len(CORRUPTIONS)  # each image scored once per corruption
    table = format_table(report).splitlines()
    assert len(table) == 1 + len(CORRUPTIONS) and table[1].startswith("none ")


def test_clean_figures_are_what_the_scores_say(crops):
    corr = robustness_report(
        SaturationScores(), crops, corruptions=["none", "greyscale", "wb_green_mild"]
    )["corruptions"]
    # none: only c0's magenta patch scores on a clean rail, and it raises an alarm
    patch = (200 - 60) / 255
    assert corr["none"]["clean_flagged"] == pytest.approx(1 / 3)
    assert corr["none"]["clean_rail_score"] == pytest.approx(PATCH_PIXELS * patch / RAIL_PIXELS)
    assert corr["none"]["clean_rail_score_per_crop"] == pytest.approx(
        PATCH_PIXELS * patch / (SIZE * 24) / 3
    )
    assert corr["none"]["auroc"] == 1.0 and corr["none"]["f1_default"] == pytest.approx(4 / 5)
    # greyscale: nothing is coloured, so nothing scores
    assert corr["greyscale"]["clean_flagged"] == 0.0 and corr["greyscale"]["clean_rail_score"] == 0
    assert corr["greyscale"]["f1_default"] == 0.0 and corr["greyscale"]["auroc"] == 0.5
    # the (0.9, 1.1, 0.95) cast tints the grey rail (108, 132, 114) and the patch (180, 66, 190)
    expected = ((RAIL_PIXELS - PATCH_PIXELS) * 24 + PATCH_PIXELS * 124) / 255 / RAIL_PIXELS
    assert corr["wb_green_mild"]["clean_rail_score"] == pytest.approx(expected, abs=1e-6)


def test_none_row_equals_the_evaluate_report(crops):
    row = robustness_report(SaturationScores(), crops, corruptions=["none"])["corruptions"]["none"]
    report = evaluate_folder(SaturationScores(), crops)
    for key in ("auroc", "ap", "fpr95", "f1_best", "k_best", "theta_best", "f1_default", "n"):
        assert row[key] == report[key]


def test_limit_seed_and_progress(crops):
    calls = []
    report = robustness_report(
        SaturationScores(),
        crops,
        corruptions=["noise", "rain"],
        limit=2,
        seed=7,
        progress=lambda d, t: calls.append((d, t)),
    )
    assert report["n"] == 2 and list(report["corruptions"]) == ["noise", "rain"]
    assert report["corruptions"]["noise"]["n_pos"] == 1  # c0 and f1: both kinds kept
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    again = robustness_report(
        SaturationScores(), crops, corruptions=["noise", "rain"], limit=2, seed=7
    )
    for name in ("noise", "rain"):
        first, second = report["corruptions"][name], again["corruptions"][name]
        assert {k: v for k, v in first.items() if k != "seconds"} == {
            k: v for k, v in second.items() if k != "seconds"
        }


def test_report_errors(crops, tmp_path):
    with pytest.raises(ValueError, match="unknown corruption"):
        robustness_report(SaturationScores(), crops, corruptions=["sepia"])
    with pytest.raises(ImageError, match="no images"):
        robustness_report(SaturationScores(), tmp_path)
    with pytest.raises(ImageError, match="not a folder"):
        robustness_report(SaturationScores(), tmp_path / "missing")


# -- the rail-mask report -------------------------------------------------------------------------


def brightness(image):
    """A fake proposer: P(rail) = mean brightness."""
    return image.astype(np.float32).mean(axis=2) / 255.0


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Two 64x48 frames: bright (200) track on a dark (40) ground, mask = the bright part."""
    root = tmp_path_factory.mktemp("frames")
    for i in range(2):
        mask = np.zeros((48, 64), np.uint8)
        mask[10:, 20 + 4 * i : 36 + 4 * i] = 1
        image = np.where(mask[..., None] == 1, 200, 40).astype(np.uint8).repeat(3, axis=2)
        write_png(root / f"s{i:06d}.png", image)
        write_png(root / f"s{i:06d}_mask.png", mask)
    return root


def test_railmask_report_iou_per_corruption(frames):
    report = railmask_report(
        frames, probability=brightness, corruptions=["none", "exposure_down", "gamma_bright"]
    )
    assert report["weights"] == "railmask" and report["n"] == 2
    corr = report["corruptions"]
    assert corr["none"]["iou"] == 1.0 and corr["none"]["iou_pooled"] == 1.0
    # x 0.6 puts the track at 120 / 255 < 0.5: nothing is proposed
    assert corr["exposure_down"]["iou"] == 0.0 and corr["exposure_down"]["iou_min"] == 0.0
    # gamma 0.6 lifts the ground to 0.33 only: still below 0.5
    assert corr["gamma_bright"]["iou"] == 1.0
    # generous (P >= 0.1) takes the ground (40 / 255 = 0.16) too: IoU = the track's share
    assert corr["none"]["iou_generous"] == pytest.approx((38 * 16) / (48 * 64))
    assert "IoU" in format_table(report).splitlines()[0]


def test_railmask_report_needs_masks(tmp_path):
    write_png(tmp_path / "a.png", np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(ImageError, match="rail mask"):
        railmask_report(tmp_path, probability=brightness, corruptions=["none"])


# -- the setting that holds under the battery -----------------------------------------------------

DULL_RED, DULL_MAUVE = (170, 90, 90), (150, 100, 150)  # saturation 0.31 and 0.20


@pytest.fixture(scope="module")
def dull_crops(tmp_path_factory):
    """Like `crops` with duller colours: a mauve patch on c0's rail, dull red obstacles."""
    return write_crops(tmp_path_factory.mktemp("dull"), DULL_MAUVE, DULL_RED)


def test_robust_setting_holds_where_the_unchanged_set_alone_would_not(dull_crops):
    grid = {"kernels": (3,), "thresholds": (0.15, 0.3, 0.5)}
    unchanged = evaluate_folder(SaturationScores(), dull_crops, **grid)
    # Unchanged: θ = 0.15 flags the mauve patch (0.20), θ = 0.5 misses the red (0.31): 0.3.
    assert pick_setting(unchanged) == (3, 0.3)
    # Saturation x 1.8 lifts the patch to 0.35 (flagged at 0.3) and the red to 0.56: only
    # θ = 0.5 stays quiet under both, so it is the setting that holds.
    kernel, theta, record = robust_setting(
        SaturationScores(), dull_crops, unchanged, corruptions=["none", "saturation_up"], **grid
    )
    assert (kernel, theta) == (3, 0.5)
    assert record["corruptions"] == ["saturation_up"]  # "none" is the unchanged report
    assert (record["images_unchanged"], record["images_corrupted"]) == (5, 5)
    assert record["at_pick"] == {
        "none": {"f1": 0.0, "clean_flagged": 0.0},
        "saturation_up": {"f1": 1.0, "clean_flagged": 0.0},
    }
    # Only "none": nothing is corrupted and the rule is the unchanged set's.
    alone = robust_setting(SaturationScores(), dull_crops, unchanged, corruptions=["none"], **grid)
    assert alone[:2] == (3, 0.3) and alone[2]["images_corrupted"] == 0


def test_a_calibrated_battery_changes_nothing_without_a_corruption(crops):
    from core.data.folder import FolderDataset
    from core.detect.pipeline import LocalDetector

    detector = LocalDetector.untrained("patchclass_k13")
    calibration = np.stack([sample.image for sample in FolderDataset(crops)])
    run = dict(corruptions=["none", "exposure_down"], kernels=(3,), thresholds=(0.5,))
    plain = robustness_report(detector, crops, **run)
    calibrated = robustness_report(detector, crops, calibration=calibration, **run)
    assert plain["calibration_crops"] is None and calibrated["calibration_crops"] == 5
    # No corruption: the calibration crops are their own reference, the network is unchanged.
    for key in ("auroc", "f1_best", "clean_rail_score"):
        assert calibrated["corruptions"]["none"][key] == pytest.approx(
            plain["corruptions"]["none"][key], abs=1e-4
        )
    # Half the exposure: the calibrated network sees the darker crops as it saw the clean ones.
    darker, corrected = (r["corruptions"]["exposure_down"] for r in (plain, calibrated))
    reference = plain["corruptions"]["none"]["clean_rail_score"]
    assert abs(corrected["clean_rail_score"] - reference) < abs(
        darker["clean_rail_score"] - reference
    )
