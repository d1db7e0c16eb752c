import numpy as np
import pytest
import torch

from core.__main__ import main
from core.io.images import read_image, write_png
from core.io.weights import save_weights, user_weights_dir
from core.models import create_model


def _tiny_autoencoder() -> None:
    torch.manual_seed(0)
    folder = user_weights_dir()
    folder.mkdir(parents=True, exist_ok=True)
    ae = create_model("autoencoder", width=4, code_channels=2).eval()
    save_weights(ae, {"model": "autoencoder"}, folder / "ae_cli.safetensors")
    diff = create_model("patchclass_k21", in_channels=6).eval()
    save_weights(
        diff, {"model": "patchclass_k21", "autoencoder": "ae_cli"}, folder / "pd_cli.safetensors"
    )


def test_reconstruct_writes_one_png_per_image_at_its_size(tmp_path, capsys):
    _tiny_autoencoder()
    rng = np.random.default_rng(0)
    images = tmp_path / "in"
    images.mkdir()
    write_png(images / "a.png", rng.integers(0, 256, (224, 224, 3), dtype=np.uint8))
    write_png(images / "b.png", rng.integers(0, 256, (100, 150, 3), dtype=np.uint8))
    write_png(images / "b_mask.png", np.zeros((100, 150), np.uint8))  # folder format: skipped
    out = tmp_path / "out"
    assert (
        main(["reconstruct", "--weights", "pd_cli", "--input", str(images), "--out", str(out)]) == 0
    )
    assert sorted(p.name for p in out.iterdir()) == ["a_reconstruction.png", "b_reconstruction.png"]
    assert read_image(out / "b_reconstruction.png").shape == (100, 150, 3)
    printed = capsys.readouterr().out
    assert "wrote 2 reconstruction(s) each with ae_cli" in printed
    assert "mean |x - x̂| over 2 image(s)" in printed and "pd_cli: " in printed


def test_reconstruct_reports_each_autoencoders_error_against_the_flat_colour_bar(tmp_path):
    import json

    from core.detect.reconstruction import flat_colour_l1, reconstruction_l1

    _tiny_autoencoder()
    rng = np.random.default_rng(1)
    images = tmp_path / "in"
    images.mkdir()
    pictures = [rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(2)]
    for name, picture in zip("ab", pictures, strict=True):
        write_png(images / f"{name}.png", picture)
    out, report = tmp_path / "out", tmp_path / "errors.json"
    args = ["reconstruct", "--weights", "ae_cli", "--input", str(images), "--out", str(out)]
    assert main([*args, "--json", str(report)]) == 0
    figures = json.loads(report.read_text())
    outputs = [read_image(out / f"{name}_reconstruction.png") for name in "ab"]
    expected = np.mean([reconstruction_l1(p, r) for p, r in zip(pictures, outputs, strict=True)])
    assert figures["images"] == 2
    assert figures["autoencoders"]["ae_cli"]["l1"] == pytest.approx(expected)
    flat = np.mean([flat_colour_l1(p) for p in pictures])
    assert figures["flat_colour_l1"] == pytest.approx(flat)


def test_reconstruct_refuses_frames_and_non_autoencoders(tmp_path, capsys):
    _tiny_autoencoder()
    frame = tmp_path / "frame.png"
    write_png(frame, np.zeros((600, 800, 3), np.uint8))
    out = tmp_path / "out"
    assert (
        main(["reconstruct", "--weights", "ae_cli", "--input", str(frame), "--out", str(out)]) == 1
    )
    assert "larger than --max-side 512" in capsys.readouterr().err
    assert (
        main(["reconstruct", "--weights", "local_rf21", "--input", str(frame), "--out", str(out)])
        == 2
    )
    assert "has no auto-encoder" in capsys.readouterr().err


def test_reconstruct_with_several_autoencoders_writes_a_side_by_side_sheet(tmp_path):
    from core.compare import sheet_shape

    _tiny_autoencoder()
    images = tmp_path / "in"
    images.mkdir()
    rng = np.random.default_rng(1)
    for name in ("a", "b", "c"):
        write_png(images / f"{name}.png", rng.integers(0, 256, (64, 96, 3), dtype=np.uint8))
    out, sheet = tmp_path / "out", tmp_path / "sheet.png"
    args = ["reconstruct", "--weights", "ae_cli", "pd_cli", "--input", str(images)]
    assert main([*args, "--out", str(out), "--sheet", str(sheet)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["ae_cli", "pd_cli"]
    assert len(list((out / "pd_cli").glob("*_reconstruction.png"))) == 3
    # 3 rows (images) x 3 columns (input + two reconstructions), no header.
    assert read_image(sheet).shape[:2] == sheet_shape(3, 3, (64, 96), has_header=False)
