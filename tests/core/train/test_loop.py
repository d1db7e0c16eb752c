import json

import pytest
import torch

from core.config import AugmentConfig, PatchSamplingConfig
from core.models import create_model
from core.train.data import PatchBatches
from core.train.loop import fit, make_schedule
from core.train.steps import PatchClassStep, make_optimizer

torch.set_num_threads(1)


def make_run(striped_pools, seed: int = 0):
    torch.manual_seed(seed)
    model = create_model("patchclass_k13")
    step = PatchClassStep(model, make_optimizer(model.parameters(), lr=0.05))
    batches = PatchBatches(
        striped_pools(), PatchSamplingConfig(sub_crop=24), AugmentConfig(), 4, seed
    )
    return step, batches


def test_schedules():
    multistep = make_schedule("multistep", 100, milestones=(0.5, 0.75), gamma=0.1)
    assert [multistep(i) for i in (0, 49, 50, 74, 75)] == pytest.approx([1, 1, 0.1, 0.1, 0.01])
    onecycle = make_schedule("onecycle", 100, warmup=0.1)
    assert onecycle(0) == pytest.approx(0.1) and onecycle(9) == pytest.approx(1.0)
    assert onecycle(99) < 0.01
    assert make_schedule("constant", 10)(5) == 1.0
    with pytest.raises(ValueError, match="schedule"):
        make_schedule("cyclic", 10)


def test_fit_learns_the_striped_task_and_logs(striped_pools, tmp_path):
    step, batches = make_run(striped_pools)
    events = []
    result = fit(
        step,
        batches,
        steps=30,
        out_dir=tmp_path,
        log_every=10,
        progress=events.append,
        progress_bar=False,
    )
    assert [e["step"] for e in events] == [10, 20, 30]
    assert result.history[-1]["loss"] < result.history[0]["loss"]
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [10, 20, 30]
    assert not step.model.training


def test_resume_matches_an_uninterrupted_run(striped_pools, tmp_path):
    step, batches = make_run(striped_pools)
    fit(step, batches, steps=6, out_dir=tmp_path / "a", log_every=3, progress_bar=False)
    uninterrupted = step.model.state_dict()

    step, batches = make_run(striped_pools)
    fit(step, batches, steps=3, out_dir=tmp_path / "b", log_every=3, progress_bar=False)
    assert (tmp_path / "b" / "checkpoint" / "progress.json").is_file()
    step, batches = make_run(striped_pools, seed=0)
    # Perturb the fresh model: resume must overwrite it with the checkpoint.
    with torch.no_grad():
        for p in step.model.parameters():
            p.add_(1.0)
    result = fit(step, batches, steps=6, out_dir=tmp_path / "b", log_every=3, progress_bar=False)
    assert result.resumed_from == 3
    for key, value in uninterrupted.items():
        assert torch.equal(value, step.model.state_dict()[key]), key
    assert [h["step"] for h in result.history] == [3, 6]


def test_same_seed_same_weights(striped_pools):
    states = []
    for _ in range(2):
        step, batches = make_run(striped_pools)
        fit(step, batches, steps=3, progress_bar=False)
        states.append(step.model.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_checkpoint_of_another_seed_is_refused(striped_pools, tmp_path):
    step, batches = make_run(striped_pools)
    fit(step, batches, steps=2, out_dir=tmp_path, progress_bar=False)
    step, batches = make_run(striped_pools)
    with pytest.raises(ValueError, match="seed"):
        fit(step, batches, steps=4, out_dir=tmp_path, seed=1, progress_bar=False)


def test_checkpoint_of_another_configuration_is_refused(striped_pools, tmp_path):
    step, batches = make_run(striped_pools)
    fit(step, batches, steps=2, out_dir=tmp_path, progress_bar=False, run_key="a")
    step, batches = make_run(striped_pools)
    with pytest.raises(ValueError, match="another configuration"):
        fit(step, batches, steps=4, out_dir=tmp_path, progress_bar=False, run_key="b")
    result = fit(step, batches, steps=4, out_dir=tmp_path, progress_bar=False, resume=False)
    assert result.resumed_from == 0


def test_sequence_batches_and_epochs(striped_pools):
    step, batches = make_run(striped_pools)
    fixed = [batches(0), batches(1)]
    result = fit(step, fixed, epochs=2, progress_bar=False, log_every=1)
    assert result.steps == 4 and len(result.history) == 4
    with pytest.raises(ValueError, match="steps"):
        fit(step, batches, progress_bar=False)


def test_read_progress_follows_a_growing_file(tmp_path):
    from core.train.run import ProgressSink, read_progress

    path = tmp_path / "progress.jsonl"
    assert read_progress(path).phase == ""  # not written yet
    sink = ProgressSink(path, quiet=True)
    sink({"phase": "data", "message": "pasting obstacles"})
    assert read_progress(path).message == "pasting obstacles"
    assert read_progress(path).eta_s is None
    sink({"phase": "train", "step": 10, "total": 40, "elapsed_s": 5.0, "loss": 0.7})
    sink({"phase": "train", "step": 20, "total": 40, "elapsed_s": 10.0, "loss": 0.5})
    with open(path, "a", encoding="utf-8") as fh:
        fh.write('{"phase": "train", "st')  # a line being written right now
    progress = read_progress(path)
    assert (progress.step, progress.total, progress.fraction) == (20, 40, 0.5)
    assert progress.eta_s == 10.0  # 0.5 s per step, 20 steps to go
    assert progress.losses == ((10, 0.7), (20, 0.5))


def test_read_progress_starts_over_for_a_second_run_in_the_file(tmp_path):
    from core.train.run import ProgressSink, read_progress

    path = tmp_path / "progress.jsonl"
    sink = ProgressSink(path, quiet=True)
    sink({"phase": "train", "step": 300, "total": 300, "elapsed_s": 100.0, "loss": 0.1})
    sink({"phase": "train", "step": 10, "total": 800, "elapsed_s": 5.0, "loss": 0.9})
    progress = read_progress(path)
    assert (progress.step, progress.total, progress.losses) == (10, 800, ((10, 0.9),))
