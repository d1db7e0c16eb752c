"""`python -m core calibrate` and `core robustness --calibrate` on tiny crops: files and errors."""

import json

import numpy as np
import pytest
import torch

from core.__main__ import main
from core.calibrate import MIN_CROPS
from core.detect.pipeline import LocalDetector
from core.io.images import write_png

torch.set_num_threads(1)


@pytest.fixture
def world_crops(monkeypatch):
    """The world's reference crops, without rendering the world."""
    crops = np.random.default_rng(1).integers(40, 140, (3, 224, 224, 3), dtype=np.uint8)
    monkeypatch.setattr("core.calibrate.world_reference_crops", lambda *a, **k: crops)
    return crops


def test_calibrate_writes_weights_that_load_anywhere(tmp_path, world_crops, write_crop_set, capsys):
    frames = write_crop_set(tmp_path / "line", brightness=0.5, n=2 * MIN_CROPS + 2)
    out = tmp_path / "line.safetensors"
    args = ["calibrate", "--untrained", "--frames", str(frames), "--out", str(out)]
    assert main([*args, "--crops", str(MIN_CROPS)]) == 0
    summary = json.loads(capsys.readouterr().out)
    # the odd crops hold an obstacle: calibration reads MIN_CROPS of the obstacle-free ones
    assert summary["frames"] == MIN_CROPS and summary["target_crops"] == MIN_CROPS
    assert summary["reference_crops"] == 3 and summary["source"] == str(frames)
    calibrated = LocalDetector.from_weights(out)
    assert calibrated.card["calibration"]["target_crops"] == MIN_CROPS
    untrained = LocalDetector.untrained()
    moved = calibrated.model.block1[0][1].running_mean
    assert not torch.allclose(moved, untrained.model.block1[0][1].running_mean)
    score = ["score", "--weights", str(out), "--input", str(frames / "img0.png")]
    assert main([*score, "--out", str(tmp_path / "scores")]) == 0
    assert (tmp_path / "scores" / "img0_score.npy").is_file()


def test_calibrate_refuses_bad_arguments(tmp_path, world_crops, write_crop_set, capsys):
    frames = write_crop_set(tmp_path / "line", brightness=0.5)
    base = ["calibrate", "--untrained", "--frames", str(frames)]
    assert main([*base, "--crops", "0", "--out", str(tmp_path / "x.safetensors")]) == 2
    assert "--crops" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "x.safetensors")]) == 2  # 2 clean crops
    assert f"at least {MIN_CROPS} crops" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "x.pt")]) == 2
    assert ".safetensors" in capsys.readouterr().err
    write_png(tmp_path / "line" / "frame.png", np.zeros((600, 800, 3), np.uint8))
    assert main([*base, "--out", str(tmp_path / "x.safetensors")]) == 2
    assert "frame" in capsys.readouterr().err and not (tmp_path / "x.safetensors").exists()


def test_robustness_calibrated_per_corruption(tmp_path, write_crop_set, capsys):
    data = write_crop_set(tmp_path / "test", brightness=1.0)
    other = write_crop_set(tmp_path / "other", brightness=1.0, seed=3, n=2 * MIN_CROPS)
    out = tmp_path / "rb.json"
    args = ["robustness", "--untrained", "--data", str(data), "--json", str(out)]
    args += ["--corruptions", "none,exposure_down", "--limit", "2"]
    assert main([*args, "--calibrate", str(other), "--calibrate-crops", str(MIN_CROPS)]) == 0
    report = json.loads(out.read_text())
    assert report["calibration_crops"] == MIN_CROPS and report["calibration_data"] == str(other)
    assert list(report["corruptions"]) == ["none", "exposure_down"]
    assert "calibrated per corruption" in capsys.readouterr().out
    assert main([*args, "--calibrate", str(data)]) == 2
    assert "another set" in capsys.readouterr().err
    assert main([*args, "--calibrate", str(other), "--calibrate-crops", "2"]) == 2
    assert "--calibrate-crops" in capsys.readouterr().err
