"""The score / evaluate / detect commands on a tiny folder-format set, plus an independent check."""

import json

import numpy as np
import pytest
import torch
from scipy.ndimage import uniform_filter
from sklearn.metrics import roc_auc_score

from core.__main__ import main
from core.data.folder import FolderDataset, Sample, write_sample
from core.detect.railmask import load_proposer
from core.evaluate import REQUIRED_KEYS
from core.io.images import write_png
from core.io.weights import save_weights
from core.models import create_model

torch.set_num_threads(1)
SIZE = 64
KERNEL, THETA = 11, 0.5


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    model = create_model("patchclass_k21").eval()
    card = {"model": "patchclass_k21", "localise": {"density_kernel": KERNEL, "threshold": THETA}}
    return save_weights(model, card, tmp_path_factory.mktemp("w") / "tiny_k21.safetensors")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    rng = np.random.default_rng(0)
    rail = np.zeros((SIZE, SIZE), np.uint8)
    rail[:, 16:48] = 1
    for i in range(6):
        image = rng.integers(40, 80, (SIZE, SIZE, 3), dtype=np.uint8)
        image[:, 16:48] = rng.integers(100, 140, (SIZE, 32, 3), dtype=np.uint8)
        if i < 3:
            obstacle = np.zeros((SIZE, SIZE), np.uint8)
            obstacle[10 + 12 * i : 24 + 12 * i, 22:40] = 1
            image[obstacle == 1] = (230, 30, 200)
            sample = Sample(f"img{i}", image, rail, obstacle, True, None)
        else:
            sample = Sample(f"img{i}", image, rail, None, False, None)
        write_sample(root, sample)
    return root


@pytest.fixture(scope="module")
def scores_dir(tmp_path_factory, weights, data_dir):
    out = tmp_path_factory.mktemp("scores")
    args = ["score", "--weights", str(weights), "--input", str(data_dir), "--out", str(out)]
    assert main(args + ["--threads", "1"]) == 0
    return out


def test_score_writes_float32_maps_of_each_image(scores_dir, data_dir):
    files = sorted(p.name for p in scores_dir.iterdir())
    assert files == [f"img{i}_score.npy" for i in range(6)]  # no *_mask / *_obstacle maps
    for i in range(6):
        scores = np.load(scores_dir / f"img{i}_score.npy")
        assert scores.dtype == np.float32 and scores.shape == (SIZE, SIZE)
        assert 0.0 <= scores.min() and scores.max() <= 1.0
        assert scores[:, :16].std() > 0  # not masked: off-rail pixels are scored too


def test_score_tiles_a_frame_using_its_mask(tmp_path, weights):
    height, width = 520, 540
    image = np.random.default_rng(1).integers(0, 255, (height, width, 3), dtype=np.uint8)
    mask = np.zeros((height, width), np.uint8)
    mask[300:, 250:290] = 1
    write_png(tmp_path / "frame.png", image)
    write_png(tmp_path / "frame_mask.png", mask)
    out = tmp_path / "out"
    args = ["score", "--weights", str(weights), "--input", str(tmp_path / "frame.png")]
    assert main(args + ["--out", str(out)]) == 0
    scores = np.load(out / "frame_score.npy")
    assert scores.shape == (height, width) and scores.dtype == np.float32
    assert scores[mask == 1].min() > 0 and scores[:100].max() == 0  # covered track, empty sky


def test_score_refuses_a_frame_without_mask(tmp_path, weights, capsys):
    write_png(tmp_path / "big.png", np.zeros((600, 700, 3), np.uint8))
    args = ["score", "--weights", str(weights), "--input", str(tmp_path / "big.png")]
    assert main(args + ["--out", str(tmp_path / "o")]) == 2
    assert "big_mask.png" in capsys.readouterr().err


def test_evaluate_writes_the_report(tmp_path, weights, data_dir):
    report_path, progress = tmp_path / "report.json", tmp_path / "progress.jsonl"
    args = ["evaluate", "--weights", str(weights), "--data", str(data_dir)]
    assert main(args + ["--json", str(report_path), "--progress", str(progress)]) == 0
    report = json.loads(report_path.read_text())
    for key in REQUIRED_KEYS + ("roc", "f1_grid", "per_image", "weights", "data"):
        assert key in report
    assert report["n"] == 6 and report["n_pos"] == 3
    assert (report["k"], report["theta"]) == (KERNEL, THETA)
    lines = [json.loads(line) for line in progress.read_text().splitlines()]
    assert lines[-1] == {"done": 6, "total": 6}


def test_evaluate_with_proposed_masks(tmp_path, weights, data_dir, capsys):
    # The shipped proposer draws each image's mask; the pixel metrics keep NAME_mask.png.
    base = ["evaluate", "--weights", str(weights), "--data", str(data_dir), "--threads", "1"]
    assert main(base + ["--json", str(tmp_path / "given.json")]) == 0
    assert main(base + ["--propose", "--json", str(tmp_path / "proposed.json")]) == 0
    assert "rail masks proposed: mean IoU" in capsys.readouterr().out
    given = json.loads((tmp_path / "given.json").read_text())
    proposed = json.loads((tmp_path / "proposed.json").read_text())
    assert (given["mask_source"], proposed["mask_source"]) == ("given", "proposed")
    assert given["pixels"] == proposed["pixels"]
    assert 0.0 <= proposed["mask_iou"] <= 1.0 and given["mask_iou"] is None
    assert all("false_regions" in p for p in proposed["per_image"])
    assert main(base + ["--propose", "generous", "--json", str(tmp_path / "generous.json")]) == 0
    assert "rail masks proposed (the seed's generous mode): mean IoU" in capsys.readouterr().out
    generous = json.loads((tmp_path / "generous.json").read_text())
    assert generous["mask_source"] == "generous" and 0.0 <= generous["mask_iou"] <= 1.0
    assert main(base + ["--propose", "--scores", str(tmp_path)]) == 2
    assert "--propose needs a detector" in capsys.readouterr().err


def test_evaluate_reports_on_the_cards_own_grid(tmp_path, data_dir, fine_grid_weights):
    # The report's grid is the card's, so it holds the default; --thresholds still overrides it.
    base = ["evaluate", "--weights", str(fine_grid_weights), "--data", str(data_dir)]
    assert main(base + ["--json", str(tmp_path / "a.json")]) == 0
    grid = json.loads((tmp_path / "a.json").read_text())["f1_grid"]
    assert (grid["kernels"], grid["thresholds"]) == ([7, 11], [0.5, 0.97])
    assert main(base + ["--thresholds", "0.3,0.6", "--json", str(tmp_path / "b.json")]) == 0
    grid = json.loads((tmp_path / "b.json").read_text())["f1_grid"]
    assert (grid["kernels"], grid["thresholds"]) == ([7, 11], [0.3, 0.6])


def test_evaluate_from_scores_equals_evaluate_from_weights(tmp_path, weights, data_dir, scores_dir):
    direct, stored = tmp_path / "direct.json", tmp_path / "stored.json"
    base = ["evaluate", "--weights", str(weights), "--data", str(data_dir)]
    assert main(base + ["--json", str(direct)]) == 0
    assert main(base + ["--scores", str(scores_dir), "--json", str(stored)]) == 0
    a, b = json.loads(direct.read_text()), json.loads(stored.read_text())
    for key in ("auroc", "ap", "f1_best", "f1_default", "k_best", "theta_best", "f1_grid"):
        assert a[key] == b[key]


def independent_scores(data_dir, scores_dir, kernels, thresholds):
    """Straightforward re-implementation: sklearn AUROC, scipy density, plain-Python F1."""
    labels, values = [], []
    per_image = []
    for sample in FolderDataset(data_dir):
        scores = np.load(scores_dir / f"{sample.name}_score.npy").astype(np.float64)
        rail = sample.rail_mask == 1
        if sample.has_obstacle:
            labels.append(sample.obstacle_mask[rail])
            values.append(scores[rail])
        per_image.append((scores * rail, sample.has_obstacle, sample.box))
    auroc = roc_auc_score(np.concatenate(labels), np.concatenate(values))
    f1 = {}
    for k in kernels:
        densities = [uniform_filter(s, k, mode="constant") for s, _, _ in per_image]
        for theta in thresholds:
            tp = fp = fn = 0
            for density, (_, positive, box) in zip(densities, per_image, strict=True):
                found = density.max() > theta
                correct = False
                if found and positive:
                    weights = np.where(density > theta, density, 0.0)
                    ys, xs = np.indices(density.shape)
                    cx = int(np.floor((weights * xs).sum() / weights.sum()))
                    cy = int(np.floor((weights * ys).sum() / weights.sum()))
                    left, top, right, bottom = box
                    correct = left < cx < right and top < cy < bottom
                if positive and correct:
                    tp += 1
                elif positive:
                    fn += 1
                elif found:
                    fp += 1
            f1[(k, theta)] = 2 * tp / (2 * tp + fp + fn) if tp else 0.0
    return auroc, f1


def test_independent_rescoring_agrees_with_core_evaluate(tmp_path, data_dir, scores_dir):
    report_path = tmp_path / "r.json"
    args = ["evaluate", "--scores", str(scores_dir), "--data", str(data_dir)]
    args += ["--k", str(KERNEL), "--theta", str(THETA), "--kernels", "7,11,21"]
    assert main(args + ["--json", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    thresholds = report["f1_grid"]["thresholds"]
    auroc, f1 = independent_scores(data_dir, scores_dir, (7, 11, 21), thresholds)
    assert report["auroc"] == pytest.approx(auroc, abs=0.005)
    assert report["f1_default"] == pytest.approx(f1[(KERNEL, THETA)], abs=0.005)
    assert report["f1_best"] == pytest.approx(max(f1.values()), abs=0.005)
    grid = np.asarray(report["f1_grid"]["f1"])
    ours = np.asarray([[f1[(k, t)] for t in thresholds] for k in (7, 11, 21)])
    np.testing.assert_allclose(grid, ours, atol=0.005)


def test_detect_writes_overlay_map_visual_and_json(tmp_path, weights, data_dir):
    out = tmp_path / "det"
    args = ["detect", "--weights", str(weights), str(data_dir / "img0.png")]
    args += ["--mask", str(data_dir / "img0_mask.png"), "--k", "7", "--theta", "0.3"]
    assert main(args + ["--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {
        "img0_overlay.png",
        "img0_anomaly.npy",
        "img0_anomaly.png",
        "img0_detections.json",
    }
    anomaly = np.load(out / "img0_anomaly.npy")
    assert anomaly.shape == (SIZE, SIZE) and anomaly.dtype == np.float32
    payload = json.loads((out / "img0_detections.json").read_text())
    assert payload["mask_source"] == "given"
    assert (payload["density_kernel"], payload["threshold"]) == (7, 0.3)
    assert payload["weights"] == str(weights)
    for key in ("found", "centroid_xy", "regions", "max_density"):
        assert key in payload


def test_unknown_weights_is_a_clear_error(tmp_path, data_dir, capsys):
    args = ["detect", "--weights", "no_such_weights", str(data_dir / "img0.png")]
    assert main(args + ["--out", str(tmp_path)]) == 2
    assert "no_such_weights" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_writes_figures(tmp_path, weights):
    out = tmp_path / "bench.json"
    assert main(["bench", "--weights", str(weights), "--repeats", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["frame_score_s"] > 0 and figures["rss_peak_mb"] > 0
    assert figures["frame_propose_median_s"] > 0
    assert figures["proposer_long_side_px"] == load_proposer("railmask").config.inference_size


def test_bench_train_step_times_each_sub_crop(tmp_path, capsys):
    out = tmp_path / "steps.json"
    args = ["bench", "--train-step", "patchclass_k13", "--sub-crop", "16", "24"]
    args += ["--batch-size", "2", "--repeats", "1", "--precision", "float32"]
    assert main([*args, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["train_steps"]
    assert [row["side_px"] for row in rows] == [16, 24]
    assert all(row["precision"] == "float32" and row["step_median_s"] > 0 for row in rows)
    assert "ms/step" in capsys.readouterr().out


def test_bench_memorise_trains_on_the_centres_of_the_first_crops(tmp_path, capsys):
    from core.io.images import write_png

    folder = tmp_path / "crops"
    folder.mkdir()
    for i in range(3):
        crop = np.zeros((48, 40, 3), np.uint8)
        crop[:, 20:] = 60 * (i + 1)  # the 32 px centre: half black, half grey
        write_png(folder / f"c{i}.png", crop)
    out = tmp_path / "memorise.json"
    args = ["bench", "--memorise", "2", "--data", str(folder), "--sub-crop", "32"]
    args += ["--batch-size", "2", "--steps", "3", "--every", "2", "--precision", "float32"]
    assert main([*args, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert (result["images"], result["side_px"], result["steps"]) == (2, 32, 3)
    assert [row["step"] for row in result["history"]] == [2, 3]
    # Half 0, half v: every pixel is v / 2 from the mean colour.
    assert result["flat_l1"] == pytest.approx(np.mean([60 / 2, 120 / 2]) / 255)
    assert "the flat mean colour scores" in capsys.readouterr().out
    assert main(["bench", "--memorise", "4", "--data", str(folder), "--sub-crop", "32"]) == 2
    assert "3 samples, fewer than --memorise" in capsys.readouterr().err
    assert main(["bench", "--memorise", "1", "--data", str(folder), "--sub-crop", "64"]) == 2
    assert "c0 is 40x48, under --sub-crop 64" in capsys.readouterr().err


def test_probe_cli_writes_a_score_per_colour(weights, data_dir, tmp_path, capsys):
    out = tmp_path / "probe.json"
    args = ["probe", "--weights", str(weights), "--data", str(data_dir), "--side", "16"]
    assert main([*args, "--threads", "1", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["n_images"] == 3  # the three obstacle-free images
    assert set(result["colours"]) >= {"white", "grey", "black", "red"}
    assert all(0.0 <= v <= 1.0 for v in result["colours"].values())
    assert "P(not railway)" in capsys.readouterr().out
