import pytest
import torch

from core.models import create_model
from core.models.ensemble import EnsembleConfig, ensemble_of
from core.models.registry import model_config

torch.set_num_threads(1)


def test_probabilities_are_the_mean_of_the_members():
    torch.manual_seed(0)
    model = create_model("ensemble", members=["patchclass_k13", "patchclass_k21"]).eval()
    x = torch.randn(2, 3, 40, 36)
    with torch.no_grad():
        probabilities = torch.softmax(model(x), dim=1)
        expected = sum(torch.softmax(m(x), dim=1) for m in model.members) / 2
    torch.testing.assert_close(probabilities, expected, atol=1e-6, rtol=0)
    assert model.receptive_field == 21  # the widest member's


def test_a_confident_member_gives_finite_logits():
    model = create_model("ensemble", members=["patchclass_k13", "patchclass_k13"]).eval()
    for member in model.members:  # both members say "railway" with probability 1 in float32
        torch.nn.init.zeros_(member.classifier.weight)
        with torch.no_grad():
            member.classifier.bias.copy_(torch.tensor([-200.0, 200.0]))
    with torch.no_grad():
        logits = model(torch.randn(1, 3, 16, 16))
    assert torch.isfinite(logits).all()
    assert torch.softmax(logits, dim=1)[:, 0].max() < 1e-30


def test_ensemble_of_copies_trained_members_and_rebuilds_from_its_config():
    torch.manual_seed(1)
    first, second = create_model("patchclass_k13"), create_model("patchclass_k21")
    model = ensemble_of([first, second]).eval()
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        assert torch.equal(model.members[0](x), first.eval()(x))
    rebuilt = create_model("ensemble", **model_config(model))
    assert model_config(rebuilt) == model_config(model)
    assert rebuilt.state_dict().keys() == model.state_dict().keys()
    assert model_config(model)["member_configs"][1] == model_config(second)


@pytest.mark.parametrize(
    ("members", "configs", "message"),
    [
        (["patchclass_k21"], [], "at least two"),
        (["patchclass_k21", "ensemble"], [], "cannot be a member"),
        (["patchclass_k21", "patchclass_k13"], [{}], "member_configs has 1"),
    ],
)
def test_bad_configs_are_refused(members, configs, message):
    with pytest.raises(ValueError, match=message):
        EnsembleConfig(members=members, member_configs=configs)


def test_a_model_not_built_by_the_registry_is_refused():
    with pytest.raises(ValueError, match="registry"):
        ensemble_of([torch.nn.Conv2d(3, 2, 1), create_model("patchclass_k13")])
