import numpy as np
import pytest
import torch
from torch import nn

from core.detect.pipeline import LocalDetector
from core.models import create_model, preprocess
from core.models.ensemble import ensemble_of
from core.models.fold import FoldedCopy, PaddedPhaseUp, batchnorm_affine, fold_batchnorm

torch.set_num_threads(1)


def _with_trained_statistics(model: nn.Module, seed: int = 0) -> nn.Module:
    """Give every BatchNorm running statistics (and affine terms) far from the identity."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, nn.BatchNorm2d) and module.running_mean is not None:
                n = module.num_features
                module.running_mean.copy_(torch.rand(n, generator=generator) * 2 - 1)
                module.running_var.copy_(torch.rand(n, generator=generator) * 2 + 0.2)
                if module.affine:
                    module.weight.copy_(torch.rand(n, generator=generator) + 0.5)
                    module.bias.copy_(torch.rand(n, generator=generator) - 0.5)
    return model.eval()


def _norms(model: nn.Module) -> int:
    return sum(isinstance(m, nn.BatchNorm2d) for m in model.modules())


def test_batchnorm_affine_is_the_eval_map():
    norm = _with_trained_statistics(nn.BatchNorm2d(3, affine=True))
    x = torch.randn(2, 3, 4, 4)
    scale, shift = batchnorm_affine(norm)
    expected = norm(x)
    got = x * scale.float().view(1, -1, 1, 1) + shift.float().view(1, -1, 1, 1)
    torch.testing.assert_close(got, expected)


# K_p -> the seed's stride-2 decoder units: one, and a second from K_p 35 on (the third block).
STRIDE_TWO_UNITS = {13: 1, 21: 1, 29: 1, 35: 2, 51: 2}


@pytest.mark.parametrize(("kernel", "units"), sorted(STRIDE_TWO_UNITS.items()))
def test_patchclass_folds_completely_and_keeps_its_output(kernel, units):
    model = _with_trained_statistics(create_model(f"patchclass_k{kernel}"))
    folded = fold_batchnorm(model)
    assert _norms(folded) == 0
    assert sum(isinstance(m, PaddedPhaseUp) for m in folded.modules()) == units
    for height, width in ((64, 64), (30, 46)):
        x = torch.randn(2, 3, height, width)
        with torch.no_grad():
            torch.testing.assert_close(folded(x), model(x), rtol=1e-4, atol=1e-4)


def test_the_model_itself_is_left_as_it_was():
    model = _with_trained_statistics(create_model("patchclass_k21")).train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    folded = fold_batchnorm(model)
    assert model.training and not folded.training
    assert _norms(model) == _norms(create_model("patchclass_k21")) > 0  # its BatchNorm is all there
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert folded.config == model.config  # attributes travel with the copy


def _ensemble() -> nn.Module:
    members = [_with_trained_statistics(create_model(f"patchclass_k{k}"), k) for k in (21, 51)]
    return ensemble_of(members)


# Every other network that scores: built, and the input shape it is checked on.
OTHER_NETWORKS = {
    "railmask": (
        lambda: create_model("railmask_unet", working_size=96, inference_size=128),
        (1, 3, 64, 96),
    ),
    "patchdiff": (lambda: create_model("patchclass_k21", in_channels=6), (1, 6, 64, 96)),
    "ensemble": (_ensemble, (1, 3, 32, 32)),
    "autoencoder": (lambda: create_model("autoencoder"), (1, 3, 64, 64)),
}


@pytest.mark.parametrize("name", sorted(OTHER_NETWORKS))
def test_other_networks_fold_completely_and_keep_their_output(name):
    build, shape = OTHER_NETWORKS[name]
    model = _with_trained_statistics(build())
    folded = fold_batchnorm(model)
    assert _norms(model) > 0 and _norms(folded) == 0
    x = torch.randn(*shape)
    with torch.no_grad():
        torch.testing.assert_close(folded(x), model(x), rtol=1e-4, atol=1e-4)


def test_what_cannot_be_folded_is_left_in_place():
    batch_statistics = nn.BatchNorm2d(4, track_running_stats=False)
    sequence = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), batch_statistics, nn.ReLU())
    assert fold_batchnorm(sequence)[1].__class__ is nn.BatchNorm2d
    log_chroma = _with_trained_statistics(create_model("patchclass_k21", colour_input="log_chroma"))
    folded = fold_batchnorm(log_chroma)
    assert _norms(folded) == 1  # only the BN after the chroma-centred first convolution stays
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(folded(x), log_chroma(x), rtol=1e-4, atol=1e-4)


def test_folded_copy_is_kept_until_the_weights_change():
    model = _with_trained_statistics(create_model("patchclass_k13"))
    cache = FoldedCopy()
    first = cache.of(model)
    assert cache.of(model) is first
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        model.classifier.bias.add_(1.0)  # an in-place update, as an optimiser step makes
    rebuilt = cache.of(model)
    assert rebuilt is not first
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(x), model(x), rtol=1e-4, atol=1e-4)
    other = _with_trained_statistics(create_model("patchclass_k13"), seed=1)
    model.load_state_dict(other.state_dict())
    assert cache.of(model) is not rebuilt
    assert cache.of(other) is not cache.of(model)  # another module: its own copy


def test_folded_copy_passes_other_callables_and_refolds_inference_tensors():
    cache = FoldedCopy()
    stand_in = lambda x: x  # noqa: E731
    assert cache.of(stand_in) is stand_in
    with torch.inference_mode():
        made_in_inference = _with_trained_statistics(create_model("patchclass_k13"))
    assert cache.of(made_in_inference) is not cache.of(made_in_inference)


def test_local_detector_scores_with_the_folded_network():
    detector = LocalDetector.untrained("patchclass_k21", seed=3)
    _with_trained_statistics(detector.model)
    crops = np.random.default_rng(0).integers(0, 256, (2, 32, 48, 3), dtype=np.uint8)
    with torch.no_grad():
        expected = torch.softmax(detector.model(preprocess(crops)), dim=1)[:, 0].numpy()
    assert _norms(detector.network()) == 0 and _norms(detector.model) > 0
    np.testing.assert_allclose(detector.score_batch(crops), expected, atol=1e-5)


def test_folded_copy_keeps_the_last_few_models():
    cache = FoldedCopy(keep=2)
    first, second, third = (create_model("patchclass_k13").eval() for _ in range(3))
    folded_first, folded_second = cache.of(first), cache.of(second)
    assert cache.of(first) is folded_first and cache.of(second) is folded_second
    cache.of(third)  # the oldest entry (first) goes
    assert cache.of(second) is folded_second
    assert cache.of(first) is not folded_first
