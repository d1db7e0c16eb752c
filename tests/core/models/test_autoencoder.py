import pytest
import torch

from core.models import create_model


@pytest.fixture(scope="module")
def autoencoder():
    torch.manual_seed(0)
    return create_model("autoencoder").eval()


def test_autoencoder_has_the_seeds_reconstruction_layers(autoencoder):
    # Seed spec §5.1: encoder + AE decoder of "8810" = 3.28 M parameters, less the 17th channel
    # and the 8 unused segmentation channels' share of conv6e's last layer.
    assert sum(p.numel() for p in autoencoder.parameters()) == 3_279_619
    assert autoencoder.config.code_channels * 7 * 7 == 784  # the "784 numbers"


@pytest.mark.parametrize("size", [(224, 224), (64, 96), (32, 32)])
def test_autoencoder_maps_multiples_of_32_to_tanh_images(autoencoder, size):
    x = torch.randn(2, 3, *size)
    with torch.no_grad():
        y = autoencoder(x)
        code = autoencoder.encode(x)
    assert y.shape == x.shape
    assert float(y.min()) >= -1.0 and float(y.max()) <= 1.0
    assert code.shape == (2, 16, size[0] // 32, size[1] // 32)
    assert float(code.min()) >= 0.0  # ReLU after the last BN, as the seed


def test_autoencoder_refuses_other_sizes_and_channels(autoencoder):
    with pytest.raises(ValueError, match="multiples of 32"):
        autoencoder(torch.randn(1, 3, 100, 224))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        autoencoder(torch.randn(1, 4, 224, 224))


def test_discriminator_matches_the_seed_and_runs_off_224():
    torch.manual_seed(0)
    critic = create_model("discriminator").eval()
    assert sum(p.numel() for p in critic.parameters()) == 2_857_921  # seed spec §5.2
    with torch.no_grad():
        assert critic(torch.randn(3, 4, 224, 224)).shape == (3, 1)
        assert critic(torch.randn(2, 4, 128, 128)).shape == (2, 1)  # pooled to 14 x 14
    unconditional = create_model("discriminator", in_channels=3)
    assert unconditional(torch.randn(2, 3, 64, 64)).shape == (2, 1)
    with pytest.raises(ValueError):
        critic(torch.randn(1, 3, 224, 224))


def test_configs_reject_bad_values():
    with pytest.raises(ValueError):
        create_model("autoencoder", width=2)
    with pytest.raises(ValueError):
        create_model("discriminator", in_channels=5)
