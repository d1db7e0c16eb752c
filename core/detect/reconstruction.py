"""Global detectors: an auto-encoder's obstacle-free reconstruction, compared with the image.

Two kinds answer the same calls as `core.detect.pipeline.LocalDetector` (``score``,
``score_crops``, ``localise``, ``default_kernel`` ...), so every command and page takes them by
name:

- `PatchDiffDetector` (the paper's global method, §III-B): a PatchClass network with 6 input
  channels sees image ‖ reconstruction and says where they differ in meaning; the anomaly map is
  its softmax channel 0, as for the local detector.
- `ReconstructionErrorDetector` (the paper's "MSE AE" / "SSIM AE" baselines, seed §6.2): the map is
  mean_c |x - x̂| or mean_c clamp(1 - SSIM_c(x, x̂), 0, 1), on the [0, 1] scale.

The reconstruction is quantised to uint8 before it is compared, exactly as PatchDiff saw it in
training (the seed trained on PNGs and tested on floats, §12.12).
"""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np

from core.detect.pipeline import LocalDetector, ScoreResult, _check_image
from core.detect.tiling import TilingConfig

ErrorKind = Literal["abs", "ssim"]
# Detectors without weights of their own: name -> (auto-encoder weights, error map).
ERROR_DETECTORS: dict[str, tuple[str, ErrorKind]] = {
    "ae_mse_error": ("ae_mse", "abs"),
    "ae_ssim_error": ("ae_ssim", "ssim"),
}


def reconstruct_batch(autoencoder: Any, crops: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Obstacle-free reconstructions of same-size crops, as uint8 RGB.

    Sides that are not multiples of 32 are padded by reflection for the network and cropped back.

    Args:
        autoencoder: `core.models.autoencoder.AutoEncoder` in eval mode.
        crops: (B, H, W, 3) uint8 RGB.
        device: torch device of the auto-encoder.

    Returns:
        (B, H, W, 3) uint8: round((x̂ + 1) * 127.5), x̂ the tanh output.
    """
    import torch

    from core.models import preprocess
    from core.models.autoencoder import SIDE_MULTIPLE

    batch = np.asarray(crops)
    if batch.ndim != 4 or batch.shape[3] != 3 or batch.dtype != np.uint8:
        raise ValueError(f"crops must be (B, H, W, 3) uint8, got {batch.shape} {batch.dtype}")
    if getattr(autoencoder, "training", False):
        raise ValueError("the auto-encoder is in training mode; call model.eval() first")
    height, width = batch.shape[1:3]
    pad_h, pad_w = -height % SIDE_MULTIPLE, -width % SIDE_MULTIPLE
    if pad_h or pad_w:
        mode = "reflect" if pad_h < height and pad_w < width else "edge"
        batch = np.pad(batch, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode=mode)
    with torch.inference_mode():
        output = autoencoder(preprocess(batch, device=device)).float()
        rgb = ((output + 1.0) * 127.5).round().clamp(0, 255).to(torch.uint8)
    rgb = rgb.permute(0, 2, 3, 1).cpu().numpy()
    return np.ascontiguousarray(rgb[:, :height, :width])


def error_map(images: np.ndarray, reconstructions: np.ndarray, kind: ErrorKind) -> np.ndarray:
    """The reconstruction-error anomaly maps of seed §6.2, in [0, 1].

    Args:
        images: (B, H, W, 3) uint8.
        reconstructions: (B, H, W, 3) uint8.
        kind: "abs": mean over RGB of |x - x̂| / 255 (the paper's "MSE AE" row); "ssim": mean over
            RGB of clamp(1 - SSIM(x, x̂), 0, 1), 11 px Gaussian window, data range 1 ("SSIM AE").

    Returns:
        (B, H, W) float32 in [0, 1].
    """
    import torch

    from core.losses.reconstruction import ssim_map

    if images.shape != reconstructions.shape:
        raise ValueError(f"shapes differ: {images.shape} vs {reconstructions.shape}")
    # np.array copies: the inputs may be read-only (cached by the app), which torch warns about.
    x = torch.from_numpy(np.array(images)).permute(0, 3, 1, 2).float() / 255.0
    y = torch.from_numpy(np.array(reconstructions)).permute(0, 3, 1, 2).float() / 255
    if kind == "abs":
        scores = (x - y).abs().mean(1)
    elif kind == "ssim":
        with torch.inference_mode():
            scores = (1 - ssim_map(x, y, data_range=1.0)).clamp(0, 1).mean(1)
    else:
        raise ValueError(f"unknown error map {kind!r}; use abs or ssim")
    return np.ascontiguousarray(scores.numpy(), dtype=np.float32)


def reconstruction_l1(image: np.ndarray, reconstruction: np.ndarray) -> float:
    """How far a reconstruction is from its input: mean |x - x̂| over pixels and RGB.

    Args:
        image: (H, W, 3) uint8, the input.
        reconstruction: (H, W, 3) uint8, the auto-encoder's output for it.

    Returns:
        A float in [0, 1] (RGB / 255): 0 is a perfect copy; the mean of `error_map`'s "abs" map.
    """
    return float(error_map(_rgb(image)[None], _rgb(reconstruction)[None], "abs").mean())


def flat_colour_l1(image: np.ndarray) -> float:
    """`reconstruction_l1` of the image against its own mean colour, everywhere.

    The bar a reconstruction must clear to carry any layout at all: an auto-encoder that only
    reproduces each crop's average colour scores this (float in [0, 1], RGB / 255).
    """
    x = _rgb(image)
    return float(np.abs(x - x.mean(axis=(0, 1))).mean() / 255.0)


def _rgb(image: np.ndarray) -> np.ndarray:
    x = np.asarray(image, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"an image must be (H, W, 3), got {x.shape}")
    return x


class _ReconstructingDetector(LocalDetector):
    """What both global detectors share: the auto-encoder, and `score` keeping its output."""

    autoencoder: Any

    def autoencoder_network(self) -> Any:
        """What reconstructing runs: `autoencoder`, BatchNorm folded (as `network`)."""
        return self._inference_copy(self.autoencoder, "the auto-encoder")

    def reconstruct(self, crops: np.ndarray) -> np.ndarray:
        """(B, H, W, 3) uint8 -> (B, H, W, 3) uint8 reconstructions (see `reconstruct_batch`)."""
        step = self.tiling.batch_size
        parts = [
            reconstruct_batch(self.autoencoder_network(), crops[i : i + step], self.device)
            for i in range(0, len(crops), step)
        ]
        return np.concatenate(parts)

    def compare(self, crops: np.ndarray, reconstructions: np.ndarray) -> np.ndarray:
        """(B, H, W, 3) uint8 twice -> (B, H, W) float32 anomaly in [0, 1]."""
        raise NotImplementedError

    def score_batch(self, crops: np.ndarray) -> np.ndarray:
        crops = np.asarray(crops)
        reconstructions = reconstruct_batch(self.autoencoder_network(), crops, self.device)
        return self.compare(crops, reconstructions)

    def score_crops(self, images: np.ndarray) -> np.ndarray:
        batch = np.asarray(images)
        if batch.ndim != 4 or batch.shape[3] != 3 or batch.dtype != np.uint8:
            raise ValueError(f"images must be (B, H, W, 3) uint8, got {batch.shape} {batch.dtype}")
        step = self.tiling.batch_size
        return np.concatenate(
            [self.score_batch(batch[i : i + step]) for i in range(0, len(batch), step)]
        )

    def score(self, image, rail_mask=None, progress=None) -> ScoreResult:
        """As `LocalDetector.score`; a crop-sized image also gets its ``reconstruction``."""
        image = _check_image(image)
        if not self.is_crop_sized(image.shape):
            return super().score(image, rail_mask, progress)
        mask, source = self.rail_mask_for(image, rail_mask)
        reconstruction = reconstruct_batch(self.autoencoder_network(), image[None], self.device)
        anomaly = self.compare(image[None], reconstruction)[0]
        if progress is not None:
            progress(1, 1)
        coverage = np.ones(image.shape[:2], dtype=bool)
        return ScoreResult(anomaly, coverage, mask, source, [], reconstruction=reconstruction[0])


class PatchDiffDetector(_ReconstructingDetector):
    """PatchDiff on image ‖ uint8 reconstruction (seed §7.2 ``patch6``).

    Args:
        model: PatchClass with ``in_channels = 6``, eval mode.
        autoencoder: the auto-encoder it was trained against, eval mode.
        card: PatchDiff's card (``localise``, ``autoencoder``).
        name, tiling, device: as `LocalDetector`.
    """

    def __init__(
        self,
        model: Any,
        autoencoder: Any,
        card: dict[str, Any] | None = None,
        *,
        name: str = "",
        tiling: TilingConfig | None = None,
        device: str | None = None,
    ) -> None:
        if getattr(getattr(model, "config", None), "in_channels", 6) != 6:
            raise ValueError("PatchDiff needs a network with 6 input channels")
        super().__init__(model, card, name=name, tiling=tiling, device=device)
        self.autoencoder = autoencoder

    def compare(self, crops: np.ndarray, reconstructions: np.ndarray) -> np.ndarray:
        import torch

        from core.models import preprocess

        network = self.network()  # refuses a model in training mode
        pairs = np.concatenate([crops, reconstructions], axis=-1)
        height, width = pairs.shape[1:3]
        pad_h, pad_w = height % 2, width % 2  # the U-Net halves once; odd sides are padded
        if pad_h or pad_w:
            pairs = np.pad(pairs, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
        with torch.inference_mode():
            logits = network(preprocess(pairs, device=self.device))
            anomaly = torch.softmax(logits.float(), dim=1)[:, 0]
        return np.ascontiguousarray(anomaly.cpu().numpy()[:, :height, :width], dtype=np.float32)


class ReconstructionErrorDetector(_ReconstructingDetector):
    """The plain reconstruction error as the anomaly map (seed §6.2; "ae_mse_error", ...).

    Args:
        autoencoder: eval mode.
        kind: "abs" or "ssim" (see `error_map`).
        card: a card whose ``localise`` holds this map's default (K_d, θ).
        name, tiling, device: as `LocalDetector`.
    """

    def __init__(
        self,
        autoencoder: Any,
        kind: ErrorKind,
        card: dict[str, Any] | None = None,
        *,
        name: str = "",
        tiling: TilingConfig | None = None,
        device: str | None = None,
    ) -> None:
        if kind not in ("abs", "ssim"):
            raise ValueError(f"unknown error map {kind!r}; use abs or ssim")
        super().__init__(autoencoder, card, name=name, tiling=tiling, device=device)
        self.autoencoder = autoencoder
        self.kind = kind

    @property
    def receptive_field(self) -> int | None:
        return None  # the error is per pixel (abs) or per 11 px window (ssim); no network K_p

    def compare(self, crops: np.ndarray, reconstructions: np.ndarray) -> np.ndarray:
        return error_map(crops, reconstructions, self.kind)


def error_detector_card(autoencoder_card: dict[str, Any], name: str, kind: ErrorKind) -> dict:
    """The card an error detector answers with: the AE's, with this map's metrics and (K, θ)."""
    card = {key: value for key, value in autoencoder_card.items() if key not in ("localise",)}
    errors = autoencoder_card.get("error_maps", {}).get(kind, {})
    ae_name = autoencoder_card.get("name")
    difference = "mean |x - x̂|" if kind == "abs" else "1 - SSIM"
    card.update(
        {
            "name": name,
            "autoencoder": ae_name,
            "error_map": kind,
            "description": f"Reconstruction-error baseline: {difference} per pixel between the "
            f"image and {ae_name}'s obstacle-free reconstruction (no network of its own)",
        }
    )
    if "localise" in errors:
        card["localise"] = errors["localise"]
    card["metrics"] = errors.get("metrics", {})
    return card


def detector_card(name_or_path: str | os.PathLike) -> dict[str, Any]:
    """The card `detector_from_weights(name_or_path)` answers with, without loading a model.

    Its own card for weights of its own; for ``ae_mse_error`` / ``ae_ssim_error`` the auto-encoder's
    card turned into the detector's (`error_detector_card`).

    Raises:
        FileNotFoundError, WeightsError: as `core.io.weights.load_card`.
    """
    from core.io.weights import load_card

    text = os.fspath(name_or_path)
    if text in ERROR_DETECTORS:
        ae_name, kind = ERROR_DETECTORS[text]
        return error_detector_card(load_card(ae_name), text, kind)
    return load_card(text)


def autoencoder_name(card: dict[str, Any]) -> str | None:
    """The auto-encoder weights a detector's card needs (PatchDiff, error map), else None."""
    name = card.get("autoencoder")
    return str(name) if name else None


def check_autoencoder_matches(card: dict[str, Any], where: str) -> None:
    """Refuse a PatchDiff whose auto-encoder was replaced after it was trained.

    PatchDiff learns what its auto-encoder's reconstructions look like; against another one
    (retrained under the same name) its map means nothing. The card's ``autoencoder_sha256`` is
    the digest of the weights it was trained against (cards without it are not checked).

    Raises:
        WeightsError: the auto-encoder's card now carries another sha256.
        FileNotFoundError: the auto-encoder the card names is missing.
    """
    from core.io.weights import WeightsError, load_card

    expected = card.get("autoencoder_sha256")
    if not expected:
        return
    ae_name = str(card["autoencoder"])
    found = str(load_card(ae_name).get("sha256", ""))
    if found != expected:
        raise WeightsError(
            f"{where}: trained against {ae_name} {str(expected)[:12]}..., but {ae_name} is now "
            f"{found[:12]}...; retrain it against these weights (python -m core train "
            f"{card.get('recipe') or 'its recipe'})"
        )


def detector_from_weights(
    name_or_path: str | os.PathLike,
    *,
    tiling: TilingConfig | None = None,
    device: str = "cpu",
    autoencoder: Any = None,
) -> LocalDetector:
    """Any detector by name or ``.safetensors`` path, built as its card says.

    Local (``local_rf21``), PatchDiff (``patchdiff_gan_hist``: the card names its auto-encoder) or
    an auto-encoder's reconstruction error (``ae_mse_error``, ``ae_ssim_error``).

    Args:
        name_or_path: a weights name, a ``.safetensors`` path with its card, or an
            `ERROR_DETECTORS` name.
        tiling: how full frames are cut into crops (default TilingConfig()).
        device: torch device of the network(s).
        autoencoder: the loaded auto-encoder the card names (eval mode, on `device`), to share one
            copy between detectors and pages; None loads it here. Ignored by local detectors.

    Raises:
        FileNotFoundError: no such weights (or the auto-encoder a PatchDiff card names).
        WeightsError: bad weights or card.
        ValueError: the weights are an auto-encoder, which reconstructs but does not score.
    """
    from core.io.weights import load_weights

    text = os.fspath(name_or_path)
    if text in ERROR_DETECTORS:
        ae_name, kind = ERROR_DETECTORS[text]
        card = detector_card(text)
        if autoencoder is None:
            autoencoder = load_weights(ae_name, device=device).model
        return ReconstructionErrorDetector(
            autoencoder, kind, card, name=text, tiling=tiling, device=device
        )
    loaded = load_weights(text, device=device)
    card = loaded.card
    if card.get("model") == "autoencoder":
        raise ValueError(
            f"{text!r} is an auto-encoder: it reconstructs (python -m core reconstruct) but does "
            f"not score; its detectors are {', '.join(ERROR_DETECTORS)} and the patchdiff_* weights"
        )
    ae_name = autoencoder_name(card)
    if ae_name:
        check_autoencoder_matches(card, text)
        if autoencoder is None:
            autoencoder = load_weights(ae_name, device=device).model
        return PatchDiffDetector(
            loaded.model, autoencoder, card, name=text, tiling=tiling, device=device
        )
    return LocalDetector(loaded.model, card, name=text, tiling=tiling, device=device)


def load_autoencoder(name_or_path: str | os.PathLike, *, device: str = "cpu"):
    """The auto-encoder behind a name, as `core.io.weights.LoadedWeights`.

    An auto-encoder's own weights, or the one a PatchDiff or reconstruction-error detector uses.

    Raises:
        ValueError: the weights are neither an auto-encoder nor a global detector.
    """
    from core.io.weights import load_weights

    text = os.fspath(name_or_path)
    card = detector_card(text)
    ae_name = autoencoder_name(card)
    if ae_name:
        return load_weights(ae_name, device=device)
    if card.get("model") == "autoencoder":
        return load_weights(text, device=device)
    raise ValueError(
        f"{text!r} ({card.get('model')}) has no auto-encoder; use ae_mse, ae_ssim, ae_gan, "
        "ae_gan_hist or a patchdiff_* / ae_*_error detector"
    )
