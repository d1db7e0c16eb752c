import numpy as np
import torch

from core.config import LocalEvalConfig
from core.train.run import _pick_default, railmask_iou

GRID = {
    "kernels": [7, 11],
    "thresholds": [0.9, 0.95],
    "f1": [[0.90, 0.80], [0.89, 0.84]],
    # Of 100 clean crops: 30 and 5 / 25 and 3 flagged (bounds 10.3 % for 5, 7.6 % for 3).
    "clean_flagged": [[0.30, 0.05], [0.25, 0.03]],
}
REPORT = {"n": 200, "n_pos": 100, "k_best": 7, "theta_best": 0.9, "f1_grid": GRID}


def events():
    seen = []
    return seen, seen.append


def test_best_is_the_validation_arg_max():
    seen, sink = events()
    assert _pick_default(None, REPORT, None, LocalEvalConfig(), sink) == {
        "density_kernel": 7,
        "threshold": 0.9,
    }


def test_bounded_keeps_the_false_alarms_shown_under_the_target():
    seen, sink = events()
    localise = _pick_default(None, REPORT, None, LocalEvalConfig(pick="bounded"), sink)
    assert (localise["density_kernel"], localise["threshold"]) == (11, 0.95)
    assert localise["pick"] == {
        "rule": "bounded",
        "set": "the validation set",
        "flag_target": 0.12,
        "f1": 0.84,
        "clean_flagged": 0.03,
    }


def test_robust_hands_the_recipes_battery_to_robust_setting(monkeypatch, tmp_path):
    calls = {}

    def fake(detector, set_dir, unchanged, **kwargs):
        calls.update(detector=detector, set_dir=set_dir, unchanged=unchanged, **kwargs)
        return 15, 0.95, {"rule": "robust"}

    monkeypatch.setattr("core.robustness.robust_setting", fake)
    choice = LocalEvalConfig(
        kernels=(7, 11), thresholds=(0.9, 0.95), pick="robust", pick_corruptions=("greyscale",)
    )
    seen, sink = events()
    localise = _pick_default("det", REPORT, tmp_path, choice, sink)
    assert localise == {"density_kernel": 15, "threshold": 0.95, "pick": {"rule": "robust"}}
    assert calls["detector"] == "det" and calls["set_dir"] == tmp_path
    assert calls["unchanged"] is REPORT and calls["corruptions"] == ("greyscale",)
    assert calls["limit"] is None  # pick_limit = 0: the whole set
    assert (calls["kernels"], calls["thresholds"]) == ((7, 11), (0.9, 0.95))
    calls["progress"](3, 10)
    assert seen[-1] == {"phase": "eval", "done": 3, "total": 10}


class _LeftHalfIsRail(torch.nn.Module):
    """Stands in for railmask_unet: rail exactly on the left half, whatever the input."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = []

    def forward(self, x, long_side=None):
        self.calls.append((tuple(x.shape), long_side))
        logits = torch.zeros(x.shape[0], 2, *x.shape[-2:])
        logits[:, 0, :, x.shape[-1] // 2 :] = 10.0  # background
        logits[:, 1, :, : x.shape[-1] // 2] = 10.0  # rail
        return logits


def test_railmask_iou_pools_frames_of_any_size_at_the_given_long_side():
    frames = [np.zeros((20, 40, 3), np.uint8), np.zeros((20, 40, 3), np.uint8)]
    frames.append(np.zeros((30, 30, 3), np.uint8))  # another size: its own forward pass
    left = np.zeros((20, 40), np.uint8)
    left[:, :20] = 1  # predicted exactly: 400 of 400
    full = np.ones((30, 30), np.uint8)  # 450 of the 900 pixels predicted
    model = _LeftHalfIsRail()
    iou = railmask_iou(model, frames, [left, left, full], batch_size=8, long_side=64)
    assert iou["iou"] == round((400 + 400 + 450) / (400 + 400 + 900), 4)
    assert iou["n"] == 3
    assert model.calls == [((2, 3, 20, 40), 64), ((1, 3, 30, 30), 64)]
