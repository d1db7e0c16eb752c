import json
from pathlib import Path

import numpy as np
import pytest
import torch

from core.__main__ import main
from core.io.weights import load_weights
from core.train.data import FramePool, PatchPools

torch.set_num_threads(1)

TINY = [
    "train.steps=4",
    "train.batch_size=2",
    "train.log_every=2",
    "train.checkpoint_every=2",
    "train.precision=float32",
    "sampling.sub_crop=32",
]


def fake_pools(config, **kwargs):
    rng = np.random.default_rng(0)
    images = np.full((3, 64, 64, 3), 80, np.uint8)
    images[:, :, ::4] = 220
    masks = np.zeros((3, 64, 64), np.uint8)
    masks[:, :, 16:48] = 1
    negatives = rng.integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)
    object_masks = masks[:1].copy()
    object_masks[:, 20:30, 10:40] = 2  # a pasted obstacle (local_rf21 trains on them)
    return PatchPools(
        images,
        masks,
        negatives,
        {"positives": "fake"},
        ("procedural", "scenes", "photos"),
        object_images=images[:1],
        object_masks=object_masks,
    )


def fake_frames(config, working_size, *, validation=False, **kwargs):
    images = np.full((2, 36, 64, 3), 50, np.uint8)
    masks = np.zeros((2, 36, 64), np.uint8)
    masks[:, 18:, 20:44] = 1
    images[masks.astype(bool)] = 200
    return FramePool(images, masks, images[:, :32, :32].copy(), {"frames": "fake"})


@pytest.fixture
def no_generation(monkeypatch):
    monkeypatch.setattr("core.train.data.prepare_patch_pools", fake_pools)
    monkeypatch.setattr("core.train.data.prepare_frame_pool", fake_frames)


def test_train_patchclass_writes_weights_card_and_run(tmp_path, no_generation, capsys):
    out = tmp_path / "tiny.safetensors"
    run_dir = tmp_path / "run"
    args = ["train", "weights_recipes/local_rf21.toml", *TINY, "--out", str(out)]
    args += ["--run-dir", str(run_dir), "--no-eval", "--quiet"]
    args += ["--progress", str(tmp_path / "progress.jsonl")]
    assert main(args) == 0
    loaded = load_weights(out)
    card = loaded.card
    assert card["model"] == "patchclass_k21" and card["receptive_field"] == 21
    assert card["resolved_config"]["train"]["steps"] == 4
    assert card["overrides"] == TINY
    assert card["recipe"] == "weights_recipes/local_rf21.toml"
    assert card["num_params"] == 93_378 and card["seed"] == 0
    assert card["train_time_s"] >= 0 and "loss" in card["train_final"]
    assert (run_dir / "metrics.jsonl").read_text().count("\n") == 2
    events = [json.loads(line) for line in (tmp_path / "progress.jsonl").read_text().splitlines()]
    assert any(e.get("step") == 4 for e in events)
    assert '"train_time_s"' in capsys.readouterr().out


def test_validate_only_rewrites_the_card_and_leaves_the_weights(
    tmp_path, no_generation, monkeypatch, capsys
):
    out = tmp_path / "tiny.safetensors"
    recipe = ["train", "weights_recipes/local_rf21.toml", *TINY]
    options = ["--out", str(out), "--quiet"]
    assert main([*recipe, *options, "--run-dir", str(tmp_path / "run"), "--no-eval"]) == 0
    trained = load_weights(out).card
    weights_bytes = out.read_bytes()
    seen = {}

    def fake_validate(detector, recipe, run_dir, sink, report_name="val_report.json"):
        seen.update(pick=recipe.eval.pick, run_dir=run_dir, model=detector.model.model_name)
        return {"fishy_val": {"auroc": 0.5}}, {"density_kernel": 15, "threshold": 0.95}

    monkeypatch.setattr("core.train.run.validate_detector", fake_validate)
    run_dir = tmp_path / "validation"
    args = [*recipe, "eval.pick=bounded", *options, "--validate-only", "--run-dir", str(run_dir)]
    assert main(args) == 0
    assert seen == {"pick": "bounded", "run_dir": run_dir, "model": "patchclass_k21"}
    card = load_weights(out).card
    assert out.read_bytes() == weights_bytes and card["sha256"] == trained["sha256"]
    assert card["localise"] == {"density_kernel": 15, "threshold": 0.95}
    assert card["metrics"] == {"fishy_val": {"auroc": 0.5}}
    assert card["resolved_config"]["eval"]["pick"] == "bounded"
    assert card["overrides"] == [*TINY, "eval.pick=bounded"]
    assert card["train_time_s"] == trained["train_time_s"] and "revalidated" in card
    assert '"density_kernel": 15' in capsys.readouterr().out
    # A recipe that differs beyond [eval] describes other weights: refused, card untouched.
    assert main([*recipe, "train.steps=5", *options, "--validate-only"]) == 2
    assert "beyond [eval]" in capsys.readouterr().err
    assert load_weights(out).card == card


def test_validate_only_may_run_on_other_threads_and_keeps_the_trained_count(
    tmp_path, no_generation, monkeypatch
):
    out = tmp_path / "tiny.safetensors"
    recipe = ["train", "weights_recipes/local_rf21.toml", *TINY]
    options = ["--out", str(out), "--quiet"]
    trained_with = [*recipe, "train.threads=1", *options, "--run-dir", str(tmp_path / "run")]
    assert main([*trained_with, "--no-eval"]) == 0
    seen = {}

    def fake_validate(detector, recipe, run_dir, sink, report_name="val_report.json"):
        seen["threads"] = torch.get_num_threads()
        return {"fishy_val": {"auroc": 0.5}}, {"density_kernel": 15, "threshold": 0.95}

    monkeypatch.setattr("core.train.run.validate_detector", fake_validate)
    try:
        args = [*recipe, "train.threads=2", *options, "--validate-only"]
        assert main([*args, "--run-dir", str(tmp_path / "validation")]) == 0
        assert seen == {"threads": 2}
    finally:
        torch.set_num_threads(1)
    card = load_weights(out).card
    # The card still says how the weights were trained: with one thread.
    assert card["resolved_config"]["train"]["threads"] == 1
    assert card["overrides"] == [*TINY, "train.threads=1"]
    assert card["revalidated_threads"] == 2


def test_train_railmask_reports_iou(tmp_path, no_generation):
    out = tmp_path / "mask.safetensors"
    args = ["train", "weights_recipes/railmask.toml", "train.steps=2", "train.batch_size=2"]
    args += ["train.precision=float32", "model.overrides.working_size=64"]
    args += ["--out", str(out), "--run-dir", str(tmp_path / "run"), "--quiet"]
    assert main(args) == 0
    card = load_weights(out).card
    assert card["model"] == "railmask_unet" and card["model_config"]["working_size"] == 64
    iou = card["metrics"]["synthetic_val"]
    assert 0.0 <= iou["iou"] <= 1.0 and iou["n"] == 2


def test_bad_override_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "weights_recipes/local_rf21.toml", "train.lrr=1"]) == 2
    assert "unknown key 'lrr'" in capsys.readouterr().err


def test_railmask_command_writes_a_binary_mask(tmp_path, monkeypatch):
    from core.io.images import read_label, write_png
    from core.io.weights import save_weights
    from core.models import create_model

    torch.manual_seed(0)
    weights = save_weights(
        create_model("railmask_unet", working_size=64), {}, tmp_path / "rm.safetensors"
    )
    image = np.random.default_rng(0).integers(0, 256, (45, 80, 3), dtype=np.uint8)
    write_png(tmp_path / "frame.png", image)
    out = tmp_path / "frame_mask.png"
    args = ["railmask", str(tmp_path / "frame.png"), "--out", str(out), "--weights", str(weights)]
    assert main([*args, "--visualize", "--threshold", "0.3"]) == 0
    mask = read_label(out)
    assert mask.shape == (45, 80) and set(np.unique(mask)) <= {0, 1}
    preview = read_label(tmp_path / "frame_mask_vis.png")
    assert np.array_equal(preview, mask * 255)
    filled_out = tmp_path / "filled.png"
    args[3] = str(filled_out)
    assert main([*args, "--threshold", "0.3", "--fill-gaps"]) == 0
    filled = read_label(filled_out)
    assert (filled >= mask).all(), "closing and hole filling only add rail"


@pytest.mark.slow
def test_train_with_real_generated_data(tmp_path, monkeypatch):
    # End to end with the embedded world: tiny data, two steps, validation on 2 + 2 fishy crops.
    monkeypatch.setattr("core.train.data.CACHE_ROOT", tmp_path / "cache")
    out = tmp_path / "real.safetensors"
    args = ["train", "weights_recipes/local_rf21.toml", "data.crops=4", "data.negatives=4"]
    args += ["data.val_fishy=2", "train.steps=2", "train.batch_size=2"]
    # Two pasted-obstacle crops from a bank of six; any kind of negative (four may hold no clutter).
    args += ["data.objects=2", "data.objects_bank=6", "sampling.negative_kinds=[]", "--quiet"]
    args += ["--out", str(out), "--run-dir", str(tmp_path / "run")]
    assert main(args) == 0
    card = load_weights(out).card
    assert card["data"]["objects"].startswith("2 rail crops with a pasted procedural obstacle")
    assert card["metrics"]["fishy_val"]["n"] == 4
    # local_rf21's [eval] pick = "robust": the default (K_d, θ) plus what the battery saw there.
    assert set(card["localise"]) == {"density_kernel", "threshold", "pick"}
    assert card["localise"]["pick"]["rule"] == "robust"


def test_train_autoencoder_then_patchdiff_against_it(tmp_path, no_generation):
    ae_out = tmp_path / "ae.safetensors"
    ae_args = ["train", "weights_recipes/ae_gan_hist.toml", "train.steps=2", "train.batch_size=2"]
    ae_args += ["train.log_every=1", "sampling.sub_crop=32", "model.overrides={width = 4}"]
    ae_args += ["loss.hist_bins=16", 'train.init_weights=""', "--out", str(ae_out)]
    ae_args += ["--run-dir", str(tmp_path / "run_ae"), "--no-eval", "--quiet"]
    assert main(ae_args) == 0
    ae = load_weights(ae_out)
    assert ae.card["model"] == "autoencoder" and ae.card["storage_dtype"] == "float16"
    assert {"d_loss", "adv", "emd", "mi", "mse"} <= set(ae.card["train_final"])
    assert ae_out.stat().st_size < 0.6 * sum(p.numel() for p in ae.model.parameters()) * 4
    pd_out = tmp_path / "pd.safetensors"
    pd_args = ["train", "weights_recipes/patchdiff_gan_hist.toml", *TINY]
    pd_args += [f"reconstruction.autoencoder={ae_out}", "reconstruction.objects=1"]
    pd_args += ["--out", str(pd_out), "--run-dir", str(tmp_path / "run_pd"), "--no-eval", "--quiet"]
    assert main(pd_args) == 0
    pd = load_weights(pd_out)
    assert (
        pd.card["autoencoder"] == str(ae_out) and pd.card["autoencoder_sha256"] == ae.card["sha256"]
    )
    assert pd.card["model_config"]["in_channels"] == 6
    assert "reconstructions" in pd.card["data"]


def _member_recipe(tmp_path, name: str, model: str, overrides=TINY) -> str:
    from core.config import apply_overrides, load_toml, parse_recipe, to_dict, to_toml

    data = load_toml("weights_recipes/local_rf21.toml")
    data["recipe"]["name"] = name
    data["model"]["name"] = model
    recipe = parse_recipe(apply_overrides(type(parse_recipe(data)), data, overrides))
    path = tmp_path / f"{name}.toml"
    path.write_text(to_toml(to_dict(recipe)))
    return str(path)


def _ensemble_recipe(path, members: list[str]):
    from core.config import to_toml

    recipe = {"name": path.stem, "kind": "ensemble"}
    path.write_text(to_toml({"recipe": recipe, "ensemble": {"members": members, "threads": 1}}))
    return path


def test_train_ensemble_trains_each_member_then_averages(tmp_path, no_generation):
    members = [
        _member_recipe(tmp_path, "m0", "patchclass_k13"),
        _member_recipe(tmp_path, "m1", "patchclass_k21"),
    ]
    recipe = _ensemble_recipe(tmp_path / "both.toml", members)
    out, run_dir = tmp_path / "both.safetensors", tmp_path / "run"
    args = ["train", str(recipe), "--out", str(out), "--run-dir", str(run_dir)]
    assert main([*args, "--no-eval", "--quiet"]) == 0
    card = load_weights(out).card
    assert card["model"] == "ensemble" and card["receptive_field"] == 21
    assert [m["recipe"] for m in card["members"]] == members
    assert [m["model"] for m in card["members"]] == ["patchclass_k13", "patchclass_k21"]
    assert [m["receptive_field"] for m in card["members"]] == [13, 21]  # the Teach page's label
    assert card["train_time_s"] == round(sum(m["train_time_s"] for m in card["members"]), 1)
    for i, member in enumerate(card["members"]):  # each member as trained alone, tensor for tensor
        alone = load_weights(run_dir / f"member{i}.safetensors")
        assert alone.card["sha256"] == member["sha256"]
        ensemble_state = load_weights(out).model.members[i].state_dict()
        assert all(torch.equal(v, ensemble_state[k]) for k, v in alone.model.state_dict().items())


def test_train_ensemble_refuses_a_member_that_is_not_local(tmp_path, no_generation, capsys):
    members = ["weights_recipes/local_rf21.toml", "weights_recipes/railmask.toml"]
    recipe = _ensemble_recipe(tmp_path / "bad.toml", members)
    run_dir = tmp_path / "run"
    args = ["train", str(recipe), "--out", str(tmp_path / "bad.safetensors"), "--quiet"]
    assert main([*args, "--run-dir", str(run_dir)]) != 0
    assert "railmask.toml: a 'railmask' recipe" in capsys.readouterr().err
    assert not run_dir.exists()  # refused before the first member trained


def test_train_ensemble_validates_the_pair_on_the_first_members_set(
    tmp_path, no_generation, monkeypatch
):
    seen = {}

    def fake_validate(detector, recipe, run_dir, sink, report_name="val_report.json"):
        seen.update(model=detector.model.model_name, data=recipe.data, grid=recipe.eval)
        return {"fishy_val": {"auroc": 0.5}}, {"density_kernel": 7, "threshold": 0.5}

    monkeypatch.setattr("core.train.run.validate_detector", fake_validate)
    members = [
        _member_recipe(tmp_path, "m0", "patchclass_k13", [*TINY, "data.val_seed=910000"]),
        _member_recipe(tmp_path, "m1", "patchclass_k21"),
    ]
    recipe = _ensemble_recipe(tmp_path / "both.toml", members)
    with open(recipe, "a") as fh:
        fh.write("\n[eval]\nkernels = [7]\nthresholds = [0.5]\n")
    out = tmp_path / "both.safetensors"
    args = ["train", str(recipe), "--out", str(out), "--run-dir", str(tmp_path / "run"), "--quiet"]
    assert main(args) == 0
    assert seen["model"] == "ensemble" and seen["data"].val_seed == 910000  # the first member's
    assert (seen["grid"].kernels, seen["grid"].thresholds) == ((7,), (0.5,))  # the ensemble's
    card = load_weights(out).card
    assert card["metrics"] == {"fishy_val": {"auroc": 0.5}}
    assert card["localise"] == {"density_kernel": 7, "threshold": 0.5}


def test_ensemble_member_paths_resolve_from_any_folder(tmp_path, monkeypatch):
    from core.train.run import REPO_ROOT, member_recipe_path

    monkeypatch.chdir(tmp_path)  # the shipped pair names its members from the repository root
    found = member_recipe_path("weights_recipes/local_rf21.toml")
    assert found == REPO_ROOT / "weights_recipes" / "local_rf21.toml"
    (tmp_path / "mine.toml").write_text("")  # a user's own member, relative to where they are
    assert member_recipe_path("mine.toml") == Path("mine.toml")
    with pytest.raises(FileNotFoundError, match="no such recipe"):
        member_recipe_path("weights_recipes/nowhere.toml")
