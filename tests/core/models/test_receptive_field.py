import pytest
import torch
from torch import nn

from core.models import create_model
from core.models.receptive_field import measure_receptive_field, measure_receptive_field_range

torch.set_num_threads(1)

# Seed spec §3.3: (max, min) receptive field over output-pixel parities.
EXPECTED = {
    "patchclass_k13": (13, 11),
    "patchclass_k21": (21, 19),
    "patchclass_k29": (29, 27),
    "patchclass_k35": (35, 31),
    "patchclass_k51": (51, 47),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_measured_receptive_field_matches_the_paper(name):
    model = create_model(name)
    measured = measure_receptive_field_range(model, size=72)
    assert (measured.largest, measured.smallest) == EXPECTED[name]
    assert measured.largest == model.receptive_field


def test_a_single_conv_has_its_kernel_size():
    conv = nn.Conv2d(3, 1, kernel_size=5, padding=2)
    conv.in_channels = 3
    assert measure_receptive_field(conv, size=32) == 5


def test_probe_too_small_is_reported():
    with pytest.raises(ValueError, match="border"):
        measure_receptive_field(create_model("patchclass_k51"), size=40)


def test_measurement_restores_training_mode():
    model = create_model("patchclass_k13").train()
    measure_receptive_field(model, size=32)
    assert model.training
