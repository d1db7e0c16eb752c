import pytest
import torch

from core.models import create_model
from core.models.patchclass import PatchClassConfig, PatchClassNet

torch.set_num_threads(1)

# Seed spec §3.4: weights + biases, BN without affine parameters.
SEED_PARAMS = {0: 56_418, 1: 93_378, 2: 167_234, 3: 277_954, 4: 425_602}
SEED_PARAMS_PATCHDIFF = {0: 57_282, 1: 94_242, 2: 168_098, 3: 278_818, 4: 426_466}


@pytest.mark.parametrize("stages", sorted(SEED_PARAMS))
def test_parameter_counts_match_the_seed(stages):
    rgb = PatchClassNet(PatchClassConfig(stages=stages))
    six = PatchClassNet(PatchClassConfig(stages=stages, in_channels=6))
    assert sum(p.numel() for p in rgb.parameters()) == SEED_PARAMS[stages]
    assert sum(p.numel() for p in six.parameters()) == SEED_PARAMS_PATCHDIFF[stages]


def test_stage1_layer_breakdown():
    model = PatchClassNet(PatchClassConfig(stages=1))
    convs = [
        m for m in model.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d))
    ]
    counts = [sum(p.numel() for p in m.parameters()) for m in convs]
    # conv0, conv1, conv2, conv3, t_conv3, t_conv2, t_conv1, t_conv0, classifier (spec §3.4)
    assert sorted(counts) == sorted([896, 9248, 9248, 18496, 18464, 9248, 18464, 9248, 66])


def test_batchnorm_has_no_affine_parameters():
    model = create_model("patchclass_k51")
    norms = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert norms and all(not m.affine for m in norms)


def test_receptive_field_property_follows_stages():
    assert [create_model(f"patchclass_k{k}").receptive_field for k in (13, 21, 29, 35, 51)] == [
        13,
        21,
        29,
        35,
        51,
    ]


def test_bad_stages_and_wrong_channels_are_refused():
    with pytest.raises(ValueError, match="stages must be one of"):
        PatchClassConfig(stages=7)
    model = create_model("patchclass_k21")
    with pytest.raises(ValueError, match=r"expected \(B, 3, H, W\)"):
        model(torch.randn(1, 4, 16, 16))


def test_odd_sizes_run_and_keep_the_size():
    model = create_model("patchclass_k35").eval()
    with torch.no_grad():
        assert model(torch.randn(1, 3, 33, 45)).shape == (1, 2, 33, 45)
