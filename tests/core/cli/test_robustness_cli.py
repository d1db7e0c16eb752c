"""`python -m core robustness` on a tiny crop set and tiny frames: the JSON schema and bad input."""

import json

import numpy as np
import pytest
import torch

from core.__main__ import main
from core.io.images import write_png
from core.io.weights import save_weights
from core.models import create_model
from core.robustness import LOCAL_KEYS, RAILMASK_KEYS

torch.set_num_threads(1)
RUN = ["none", "greyscale", "jpeg_q20"]


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    model = create_model("patchclass_k21").eval()
    card = {"model": "patchclass_k21", "localise": {"density_kernel": 11, "threshold": 0.5}}
    return save_weights(model, card, tmp_path_factory.mktemp("w") / "tiny_k21.safetensors")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory, write_crop_set):
    return write_crop_set(tmp_path_factory.mktemp("crops"))


def check_schema(report, keys, names, data):
    assert report["data"] == str(data)
    assert list(report["corruptions"]) == names
    for name, entry in report["corruptions"].items():
        for key in keys:
            assert entry[key] is None or 0.0 <= entry[key] <= 1.0, (name, key)


def test_local_weights_report(weights, data_dir, tmp_path, capsys):
    out = tmp_path / "rb.json"
    args = ["robustness", "--weights", str(weights), "--data", str(data_dir), "--json", str(out)]
    assert main(args + ["--corruptions", ",".join(reversed(RUN)), "--limit", "3"]) == 0
    report = json.loads(out.read_text())
    check_schema(report, LOCAL_KEYS, RUN, data_dir)
    assert report["weights"] == str(weights) and report["n"] == 3 and report["k"] == 11
    assert all(report["corruptions"][n]["n"] == 3 for n in RUN)
    assert report["corruptions"]["none"]["auroc"] is not None  # img1 has obstacle pixels
    printed = capsys.readouterr().out.splitlines()
    rows = [line.split()[0] for line in printed if line.split() and line.split()[0] in RUN]
    assert rows == RUN


def test_each_entry_is_on_the_cards_own_grid(data_dir, tmp_path, fine_grid_weights):
    # So that every entry's f1_grid holds the card's default, even beyond the paper's θ = 0.95.
    out = tmp_path / "rb.json"
    weights = str(fine_grid_weights)
    args = ["robustness", "--weights", weights, "--data", str(data_dir), "--json", str(out)]
    assert main(args + ["--corruptions", "none,greyscale", "--limit", "2"]) == 0
    for entry in json.loads(out.read_text())["corruptions"].values():
        grid = entry["f1_grid"]
        assert (grid["kernels"], grid["thresholds"]) == ([7, 11], [0.5, 0.97])
        i, j = grid["kernels"].index(7), grid["thresholds"].index(0.97)
        assert grid["f1"][i][j] == pytest.approx(entry["f1_default"])


def test_railmask_report(tmp_path, capsys):
    frames = tmp_path / "frames"
    mask = np.zeros((64, 96), np.uint8)
    mask[20:, 40:56] = 1
    image = np.where(mask[..., None] == 1, 170, 80).astype(np.uint8).repeat(3, axis=2)
    for i in range(2):
        write_png(frames / f"s{i:06d}.png", image)
        write_png(frames / f"s{i:06d}_mask.png", mask)
    out = tmp_path / "rm.json"
    args = ["robustness", "--weights", "railmask", "--data", str(frames), "--json", str(out)]
    assert main(args + ["--corruptions", "none,greyscale"]) == 0
    report = json.loads(out.read_text())
    assert report["weights"] == "railmask" and report["n"] == 2
    check_schema(report, RAILMASK_KEYS, ["none", "greyscale"], frames)
    assert "IoU" in capsys.readouterr().out


def test_list_prints_every_corruption(capsys):
    assert main(["robustness", "--list"]) == 0
    assert "wb_green_mild" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--corruptions", "none,sepia"], "unknown corruption"),
        (["--limit", "0"], "--limit must be >= 1"),
        (["--weights", "no_such_weights"], "no weights named"),
    ],
)
def test_bad_arguments_fail_cleanly(data_dir, capsys, extra, message):
    assert main(["robustness", "--data", str(data_dir), *extra]) == 2
    assert message in capsys.readouterr().err


def test_missing_or_empty_folder_fails_cleanly(weights, tmp_path, capsys):
    assert main(["robustness", "--weights", str(weights), "--data", str(tmp_path / "x")]) == 2
    assert "no such data folder" in capsys.readouterr().err
    assert main(["robustness", "--weights", str(weights), "--data", str(tmp_path)]) == 2
    assert "no images" in capsys.readouterr().err
    assert main(["robustness"]) == 2
    assert "--data DIR is required" in capsys.readouterr().err
