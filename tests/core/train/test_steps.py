import pytest
import torch

from core.models import create_model
from core.train import steps as steps_module
from core.train.data import SegmentationBatch
from core.train.steps import (
    PatchClassStep,
    RailMaskStep,
    make_optimizer,
    native_bfloat16,
    resolve_precision,
)

torch.set_num_threads(1)


def fixed_batch(size: int = 24) -> SegmentationBatch:
    generator = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (4, size, size, 3), dtype=torch.uint8, generator=generator)
    images[:2, :, ::3] = 255  # positives have a stripe pattern
    target = torch.zeros(4, size, size, dtype=torch.uint8)
    target[:2] = 1
    mask = torch.zeros(4, size, size, dtype=torch.bool)
    mask[:, :, size // 4 : 3 * size // 4] = True
    return SegmentationBatch(images=images, target=target, loss_mask=mask)


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_steps_on_a_fixed_batch_reduce_the_loss(precision):
    torch.manual_seed(0)
    model = create_model("patchclass_k13")
    step = PatchClassStep(model, make_optimizer(model.parameters(), lr=0.05), precision=precision)
    batch = fixed_batch()
    losses = [step(batch)["loss"] for _ in range(8)]
    assert losses[-1] < losses[0]


def test_patchclass_step_reports_accuracy_and_recall():
    model = create_model("patchclass_k13")
    metrics = PatchClassStep(model, make_optimizer(model.parameters()))(fixed_batch())
    assert set(metrics) == {"loss", "accuracy", "recall_0"}
    assert 0.0 <= metrics["accuracy"] <= 1.0


def test_railmask_step_reports_iou():
    model = create_model("railmask_unet", working_size=64)
    batch = fixed_batch(32)
    batch = SegmentationBatch(batch.images, batch.target, torch.ones_like(batch.loss_mask))
    metrics = RailMaskStep(model, make_optimizer(model.parameters(), "adamw", lr=1e-3))(batch)
    assert 0.0 <= metrics["iou"] <= 1.0


def test_bad_names_are_refused():
    model = create_model("patchclass_k13")
    with pytest.raises(ValueError, match="optimizer"):
        make_optimizer(model.parameters(), "lion")
    with pytest.raises(ValueError, match="precision"):
        PatchClassStep(model, make_optimizer(model.parameters()), precision="fp8")


def test_native_bfloat16_reads_the_cpu_flags(tmp_path):
    def cpuinfo(flags: str) -> str:
        path = tmp_path / "cpuinfo"
        path.write_text(f"processor\t: 0\nflags\t\t: fpu sse2 {flags}\n\n", encoding="utf-8")
        return str(path)

    assert native_bfloat16(cpuinfo("avx2 fma")) is False
    assert native_bfloat16(cpuinfo("avx512f avx512_bf16")) is True
    assert native_bfloat16(cpuinfo("amx_tile amx_bf16")) is True
    assert native_bfloat16(str(tmp_path / "missing")) is False


@pytest.mark.parametrize(("native", "expected"), [(True, "bfloat16"), (False, "float32")])
def test_auto_precision_takes_bfloat16_only_where_native(monkeypatch, native, expected):
    monkeypatch.setattr(steps_module, "native_bfloat16", lambda: native)
    assert resolve_precision("auto") == expected
    assert resolve_precision("float32") == "float32"
    assert resolve_precision("bfloat16") == "bfloat16"
    model = create_model("patchclass_k13")
    step = PatchClassStep(model, make_optimizer(model.parameters()), precision="auto")
    assert step.precision == expected


@pytest.mark.parametrize(
    ("model", "side", "kind"),
    [("patchclass_k13", 16, "patchclass"), ("autoencoder", 32, "reconstruction")],
)
def test_time_train_steps_runs_the_models_own_step_and_keeps_torch_rng(model, side, kind):
    from core.train.steps import time_train_steps

    before = torch.random.get_rng_state()
    row = time_train_steps(model, batch_size=2, side=side, repeats=2, warmup=1)
    assert torch.equal(before, torch.random.get_rng_state())
    assert row["step"] == kind and row["side_px"] == side
    assert row["precision"] in ("float32", "bfloat16")
    assert 0 < row["step_min_s"] <= row["step_median_s"]
    assert row["images_per_s"] == pytest.approx(2 / row["step_median_s"])
    with pytest.raises(ValueError, match="repeats"):
        time_train_steps(repeats=0)


def test_memorise_autoencoder_measures_the_crops_it_trains_on_and_repeats_itself():
    import numpy as np

    from core.detect.reconstruction import flat_colour_l1
    from core.train.steps import memorise_autoencoder

    rng = np.random.default_rng(0)
    crops = rng.integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    before = torch.random.get_rng_state()
    runs = [
        memorise_autoencoder(crops, steps=3, every=2, batch_size=2, precision="float32")
        for _ in range(2)
    ]
    assert torch.equal(before, torch.random.get_rng_state())
    first = runs[0]
    assert [row["step"] for row in first["history"]] == [2, 3]  # every 2nd and the last
    assert all(0.0 <= row["l1"] <= 1.0 for row in first["history"])
    assert [r["l1"] for r in first["history"]] == [r["l1"] for r in runs[1]["history"]]
    assert first["flat_l1"] == pytest.approx(np.mean([flat_colour_l1(c) for c in crops]))
    assert (first["images"], first["side_px"], first["precision"]) == (3, 32, "float32")
    with pytest.raises(ValueError, match="uint8"):
        memorise_autoencoder(crops.astype(np.float32))
    with pytest.raises(ValueError, match="steps"):
        memorise_autoencoder(crops, steps=0)


def _distance(model, start) -> float:
    pairs = zip(model.parameters(), start, strict=True)
    return sum(float((p.detach() - s).pow(2).sum()) for p, s in pairs)


def test_an_anchored_step_stays_nearer_its_starting_weights():
    batch = fixed_batch()
    moved = {}
    for anchor in (0.0, 50.0):
        torch.manual_seed(0)
        model = create_model("patchclass_k13")
        start = [p.detach().clone() for p in model.parameters()]
        step = PatchClassStep(model, make_optimizer(model.parameters(), lr=0.05), anchor=anchor)
        for _ in range(6):
            before = _distance(model, start)
            metrics = step(batch)
        moved[anchor] = _distance(model, start)
        if anchor:
            # The penalty is ½ the squared distance the step started from; the snapshot is the
            # starting point, not a reference to the moving weights.
            assert metrics["anchor_penalty"] == pytest.approx(0.5 * before, rel=1e-4)
            assert _distance(model, step.anchor_weights) == pytest.approx(moved[anchor])
        else:
            assert "anchor_penalty" not in metrics and step.anchor_weights is None
    assert 0.0 < moved[50.0] < 0.5 * moved[0.0]


def test_a_negative_anchor_is_refused():
    model = create_model("patchclass_k13")
    with pytest.raises(ValueError, match="anchor"):
        PatchClassStep(model, make_optimizer(model.parameters()), anchor=-1.0)
