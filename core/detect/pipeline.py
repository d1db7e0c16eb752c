"""LocalDetector: image (+ rail mask) -> anomaly map -> detections, with weights from a card.

The anomaly map s is the network's softmax probability of "not railway" (channel 0), the paper's
local score. `LocalDetector.score` handles the scale question (crop vs. full frame, see
`core.detect.tiling`); `detect` adds the density / threshold / centroid step
(`core.detect.localise`) with the card's default (K_d, θ) unless given. On a full frame the
density is made in each crop at the crop's scale (`ScoreResult.density`), as on the crops the
(K_d, θ) were chosen on; the averaged frame map s is what is shown and what pixel AUROC reads.

Detectors are cached per process by weights name (`load_detector`) and never mutated per call: the
(K_d, θ) of a call are arguments, not state, so one instance can serve every caller.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from core.detect.localise import (
    Localisation,
    check_kernel,
    check_threshold,
    density_map,
    localise_density,
)
from core.detect.tiling import (
    TilingConfig,
    crop_boxes_all_tracks,
    crop_density,
    crop_masks,
    paste_back,
    score_boxes,
)
from core.io.weights import DEFAULT_DETECTOR

Progress = Callable[[int, int], None]
MaskSource = Literal["given", "proposed"]
# PatchClass21 in the paper (seed §7.7); used when a card carries no `localise` setting.
FALLBACK_KERNEL = 11
FALLBACK_THRESHOLD = 0.95


@dataclass(frozen=True, slots=True)
class ScoreResult:
    """A scored image.

    Attributes:
        anomaly_map: (H, W) float32 in [0, 1], 1 = anomalous; NOT masked by the rail mask; 0 where
            no crop covered the pixel.
        coverage: (H, W) bool, True where the network scored the pixel.
        rail_mask: (H, W) uint8 {0, 1} used (given or proposed).
        mask_source: "given" or "proposed".
        crops: the crop boxes scored, frame px; [] when the image was scored whole.
        reconstruction: (H, W, 3) uint8, the obstacle-free reconstruction a global detector
            compared the image with (crop-sized images); None for local detectors and frames.
        crop_maps: (len(crops), S, S) float32, each crop's own anomaly map at the network's
            size S, which `density` localises on; None when the image was scored whole.
        crop_masks: (len(crops), S, S) uint8 {0, 1}, `rail_mask` cut like the crops.
    """

    anomaly_map: np.ndarray = field(repr=False)
    coverage: np.ndarray = field(repr=False)
    rail_mask: np.ndarray = field(repr=False)
    mask_source: MaskSource
    crops: list = field(default_factory=list)
    reconstruction: np.ndarray | None = field(default=None, repr=False)
    crop_maps: np.ndarray | None = field(default=None, repr=False)
    crop_masks: np.ndarray | None = field(default=None, repr=False)

    @property
    def scored_whole(self) -> bool:
        return not self.crops

    def density(self, density_kernel: int) -> np.ndarray:
        """The density ρ detection thresholds: (H, W) float32 in [0, 1], K_d odd px.

        A whole image: the K_d mean of s inside the rail mask (`density_map`). A frame scored in
        crops: each crop's ρ at the crop's scale, the highest crop kept (`crop_density`), so that
        the card's (K_d, θ), chosen on crops, mean the same on a frame.
        """
        if self.crop_maps is None or self.crop_masks is None:
            return density_map(self.anomaly_map, self.rail_mask, density_kernel)
        return crop_density(
            self.crops, self.crop_maps, self.crop_masks, self.anomaly_map.shape, density_kernel
        )


@dataclass(frozen=True, slots=True)
class DetectionResult:
    """Score map plus localisation at one (K_d, θ).

    Attributes:
        score: the ScoreResult.
        localisation: density, threshold, centroid and regions.
        density_kernel: K_d used, px.
        threshold: θ used.
        weights: name or path of the weights.
    """

    score: ScoreResult
    localisation: Localisation
    density_kernel: int
    threshold: float
    weights: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready summary (no arrays): found, centroid, regions, K_d, θ, mask source, crops."""
        loc = self.localisation
        height, width = self.score.anomaly_map.shape
        return {
            "weights": self.weights,
            "image_size": [width, height],
            "density_kernel": self.density_kernel,
            "threshold": self.threshold,
            "found": loc.found,
            "centroid_xy": None if loc.centroid_xy is None else list(loc.centroid_xy),
            "max_density": loc.max_density,
            "regions": [r.to_json() for r in loc.regions],
            "mask_source": self.score.mask_source,
            "scored_whole": self.score.scored_whole,
            "crops": [list(c.box) if hasattr(c, "box") else list(c) for c in self.score.crops],
            "coverage_of_rail": _coverage_of_rail(self.score),
        }


def _coverage_of_rail(score: ScoreResult) -> float:
    rail = score.rail_mask != 0
    n = int(rail.sum())
    return float((score.coverage & rail).sum() / n) if n else 0.0


# The shipped rail-mask proposer; an adapted detector's card may name its own (`card_proposer`).
DEFAULT_PROPOSER = "railmask"


def card_proposer(card: Mapping[str, Any] | None) -> str:
    """The rail-mask proposer a detector proposes its masks with: weights name or path.

    An adapted detector's card names the proposer fine-tuned with it on the same line
    (``proposer``, written by `core adapt --railmask` only where it beat the shipped one on the
    held-out frames); every other detector uses the shipped `DEFAULT_PROPOSER`.
    """
    return str((card or {}).get("proposer") or DEFAULT_PROPOSER)


def propose_rail_mask(
    image: np.ndarray, weights: str = DEFAULT_PROPOSER, *, generous: bool = False
) -> np.ndarray:
    """The rail mask the detector looks in when none is given: P(rail) >= 0.5, gaps filled.

    Gaps are closed and holes filled because an obstacle on the track is not "rail" to the
    network but must stay inside the mask for the detector to look at it. `generous` is the
    seed's mode (P(rail) >= 0.1, gaps filled). It keeps a little more of each obstacle inside the
    mask, but it spills past the track, and the detector flags the spill. On 60 + 60 fresh whole
    frames (world and held-out style), unchanged and under three corruptions, the 0.5 mask gave
    88 true detections and 14 false alarms at `local_rf21`'s default where the generous one gave
    81 and 30; a region fell on the obstacle in 99 and 100 of 204 obstacle frames
    (docs/BENCHMARKS.md, "The proposed mask the detector looks in").

    Returns:
        (H, W) uint8 {0, 1}.
    """
    from core.detect import railmask

    try:
        return railmask.propose_rail_mask(image, weights=weights, fill_gaps=True, generous=generous)
    except FileNotFoundError as err:
        raise FileNotFoundError(
            f"no rail mask was given and none can be proposed ({err}); give a rail mask"
        ) from err


def _check_image(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(
            f"image must be (H, W, 3) uint8 RGB, got shape {arr.shape} dtype {arr.dtype}"
        )
    if min(arr.shape[:2]) < 2:
        raise ValueError(f"image is too small to score: {arr.shape[1]}x{arr.shape[0]}")
    return arr


def _check_mask(rail_mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    mask = np.asarray(rail_mask)
    if mask.shape != shape:
        raise ValueError(
            f"rail mask is {mask.shape[1] if mask.ndim > 1 else '?'}x{mask.shape[0]} but the image "
            f"is {shape[1]}x{shape[0]}; a rail mask must have exactly the image's size"
        )
    return (mask != 0).astype(np.uint8)


class LocalDetector:
    """A local (small receptive field) network scoring railway images.

    Args:
        model: a PatchClass-style ``nn.Module`` in eval mode: (B, 3, H, W) normalised, H and W
            even -> logits (B, 2, H, W), channel 0 = "not railway".
        card: its weights card (``localise`` gives the default K_d and θ).
        name: weights name or path, for reports.
        tiling: how full frames are cut into crops (default TilingConfig()).
        device: torch device for the forward pass; None = where the model's parameters are.
    """

    def __init__(
        self,
        model: Any,
        card: dict[str, Any] | None = None,
        *,
        name: str = "",
        tiling: TilingConfig | None = None,
        device: str | None = None,
    ) -> None:
        self.model = model
        self.card = dict(card or {})
        self.name = name or str(self.card.get("name", ""))
        self.tiling = tiling or TilingConfig()
        from core.models.fold import FoldedCopy  # torch is imported only when a model is

        self._folded = FoldedCopy()
        if device is None:
            # A model handed over by the training loop may live on the GPU.
            parameter = next(iter(getattr(model, "parameters", lambda: iter(()))()), None)
            device = str(parameter.device) if parameter is not None else "cpu"
        self.device = device

    @classmethod
    def from_weights(
        cls,
        name_or_path: str | os.PathLike = DEFAULT_DETECTOR,
        *,
        tiling: TilingConfig | None = None,
        device: str = "cpu",
    ) -> LocalDetector:
        """Load shipped weights by name, or a ``.safetensors`` file with its card beside it."""
        from core.io.weights import load_weights

        loaded = load_weights(name_or_path, device=device)
        return cls(
            loaded.model, loaded.card, name=os.fspath(name_or_path), tiling=tiling, device=device
        )

    @classmethod
    def untrained(
        cls, model_name: str = "patchclass_k21", *, seed: int = 0, device: str = "cpu"
    ) -> LocalDetector:
        """A randomly initialised network (for timing and tests; its scores mean nothing)."""
        import torch

        from core.models import create_model

        with torch.random.fork_rng(devices=[]):  # seed the init without touching global state
            torch.manual_seed(seed)
            model = create_model(model_name)
        model = model.to(device).eval()
        card = {"name": f"untrained:{model_name}", "model": model_name}
        return cls(model, card, name=card["name"], device=device)

    @property
    def receptive_field(self) -> int | None:
        """K_p in px (from the model, else the card), None if unknown."""
        value = getattr(self.model, "receptive_field", None) or self.card.get("receptive_field")
        return None if value is None else int(value)

    def _localise_default(self, key: str, fallback: float) -> float:
        setting = self.card.get("localise") or {}
        return setting.get(key, fallback)

    @property
    def default_kernel(self) -> int:
        """K_d from the card's ``localise.density_kernel`` (paper PatchClass21's 11 if absent)."""
        return check_kernel(self._localise_default("density_kernel", FALLBACK_KERNEL))

    @property
    def default_threshold(self) -> float:
        """θ from the card's ``localise.threshold`` (paper PatchClass21's 0.95 if absent)."""
        return check_threshold(self._localise_default("threshold", FALLBACK_THRESHOLD))

    def _inference_copy(self, module: Any, what: str) -> Any:
        """`module` with its BatchNorm folded (`core.models.fold`): same output, faster.

        `module` itself stays as trained, for calibration, fine-tuning and saving.

        Raises:
            ValueError: `module` is in training mode (its BatchNorm would use batch statistics
                and update the running ones; the folded copy would hide that).
        """
        if getattr(module, "training", False):
            raise ValueError(f"{what} is in training mode; call model.eval() first")
        return self._folded.of(module)

    def network(self) -> Any:
        """What scoring runs: `model`, BatchNorm folded (see `_inference_copy`)."""
        return self._inference_copy(self.model, "the detector's model")

    def score_batch(self, crops: np.ndarray) -> np.ndarray:
        """Run the network on a batch of same-size crops.

        Args:
            crops: (B, H, W, 3) uint8 RGB; H and W even.

        Returns:
            (B, H, W) float32 P("not railway") in [0, 1].
        """
        import torch

        from core.models import preprocess

        network = self.network()  # refuses a model in training mode
        if not crops.flags.writeable:  # torch.from_numpy warns on read-only arrays (decoded PNGs)
            crops = crops.copy()
        with torch.inference_mode():
            logits = network(preprocess(crops, device=self.device))
            if logits.ndim != 4 or logits.shape[1] != 2 or logits.shape[2:] != crops.shape[1:3]:
                raise ValueError(
                    f"model returned logits of shape {tuple(logits.shape)}, expected "
                    f"(B, 2, {crops.shape[1]}, {crops.shape[2]})"
                )
            anomaly = torch.softmax(logits.float(), dim=1)[:, 0]
        return np.ascontiguousarray(anomaly.cpu().numpy(), dtype=np.float32)

    def score_crops(self, images: np.ndarray) -> np.ndarray:
        """Score same-size crop-sized images whole, in batches of `tiling.batch_size`.

        Args:
            images: (B, H, W, 3) uint8 RGB, any H and W (odd sides are padded by one reflected
                pixel for the U-Net's halving and cropped back).

        Returns:
            (B, H, W) float32 P("not railway") in [0, 1].
        """
        batch = np.asarray(images)
        if batch.ndim != 4 or batch.shape[3] != 3 or batch.dtype != np.uint8:
            raise ValueError(f"images must be (B, H, W, 3) uint8, got {batch.shape} {batch.dtype}")
        height, width = batch.shape[1:3]
        pad_h, pad_w = height % 2, width % 2
        if pad_h or pad_w:
            batch = np.pad(batch, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="reflect")
        step = self.tiling.batch_size
        maps = [self.score_batch(batch[i : i + step]) for i in range(0, len(batch), step)]
        return np.concatenate(maps)[:, :height, :width]

    def _score_whole(self, image: np.ndarray) -> np.ndarray:
        return self.score_crops(image[None])[0]

    def is_crop_sized(self, shape: tuple[int, ...]) -> bool:
        """True when an image of this (H, W, ...) shape is scored whole, at native scale."""
        return max(shape[:2]) <= self.tiling.whole_max_side

    def anomaly_map(
        self,
        image: np.ndarray,
        rail_mask: np.ndarray | None = None,
        progress: Progress | None = None,
    ) -> tuple[np.ndarray, np.ndarray, list]:
        """The network's map without the mask bookkeeping of `score`.

        A crop-sized image needs no mask; a larger frame needs one to place the crops.

        Returns:
            (anomaly_map (H, W) float32 in [0, 1], coverage (H, W) bool, crop boxes).

        Raises:
            ValueError: a full frame without a rail mask, or bad shapes.
        """
        image = _check_image(image)
        shape = image.shape[:2]
        if self.is_crop_sized(shape):
            anomaly = self._score_whole(image)
            if progress is not None:
                progress(1, 1)
            return anomaly, np.ones(shape, dtype=bool), []
        anomaly, coverage, boxes, _ = self._score_frame(image, rail_mask, progress)
        return anomaly, coverage, boxes

    def _score_frame(
        self, image: np.ndarray, rail_mask: np.ndarray | None, progress: Progress | None
    ) -> tuple[np.ndarray, np.ndarray, list, np.ndarray]:
        """A frame in crops along the track: (averaged map, coverage, boxes, crop maps)."""
        shape = image.shape[:2]
        if rail_mask is None:
            raise ValueError(
                f"a {shape[1]}x{shape[0]} frame is scored in crops along the track and needs a "
                f"rail mask (images up to {self.tiling.whole_max_side} px are scored whole)"
            )
        mask = _check_mask(rail_mask, shape)
        boxes = crop_boxes_all_tracks(mask, self.tiling)
        maps = score_boxes(image, boxes, self.score_batch, self.tiling, progress)
        anomaly, coverage = paste_back(boxes, maps, shape, "mean")
        return anomaly, coverage, boxes, maps

    def score(
        self,
        image: np.ndarray,
        rail_mask: np.ndarray | None = None,
        progress: Progress | None = None,
    ) -> ScoreResult:
        """Anomaly map of an image: whole if it is crop-sized, else crops along the track.

        Args:
            image: (H, W, 3) uint8 RGB.
            rail_mask: (H, W) {0, 1}; None -> `propose_rail_mask` with `card_proposer(card)`.
            progress: progress(done, total) in crops (one step for a whole image).

        Returns:
            ScoreResult.

        Raises:
            ValueError: bad image or mask shape/dtype.
        """
        image = _check_image(image)
        mask, source = self.rail_mask_for(image, rail_mask)
        if self.is_crop_sized(image.shape):
            anomaly, coverage, _ = self.anomaly_map(image, mask, progress)
            return ScoreResult(anomaly, coverage, mask, source)
        anomaly, coverage, boxes, maps = self._score_frame(image, mask, progress)
        masks = crop_masks(mask, boxes, self.tiling.crop_out)
        return ScoreResult(anomaly, coverage, mask, source, boxes, crop_maps=maps, crop_masks=masks)

    def rail_mask_for(
        self, image: np.ndarray, rail_mask: np.ndarray | None
    ) -> tuple[np.ndarray, MaskSource]:
        """The given rail mask checked against the image, or one proposed: (mask, source)."""
        shape = image.shape[:2]
        if rail_mask is None:
            return _check_mask(self.propose(image), shape), "proposed"
        return _check_mask(rail_mask, shape), "given"

    def propose(self, image: np.ndarray, *, generous: bool = False) -> np.ndarray:
        """The rail mask this detector looks in when none is given (`propose_rail_mask`).

        An adapted detector may name the proposer adapted with it (`core adapt --railmask`).
        """
        return propose_rail_mask(image, card_proposer(self.card), generous=generous)

    def localise(
        self,
        score: ScoreResult,
        density_kernel: int | None = None,
        threshold: float | None = None,
    ) -> Localisation:
        """Localise on a ScoreResult (the cheap step a K_d / θ change reruns)."""
        k = self.default_kernel if density_kernel is None else density_kernel
        t = self.default_threshold if threshold is None else threshold
        return localise_score(score, k, t)


def localise_score(score: ScoreResult, density_kernel: int, threshold: float) -> Localisation:
    """Density, threshold, centroid and regions of a scored image at (K_d, θ).

    The density is `ScoreResult.density`: a frame's crops are localised at their own scale.
    """
    kernel = check_kernel(density_kernel)
    return localise_density(score.density(kernel), kernel, threshold)


@functools.lru_cache(maxsize=8)
def load_detector(weights: str = DEFAULT_DETECTOR) -> LocalDetector:
    """Cached detector of any kind by name (one per name per process; do not mutate).

    See `core.detect.reconstruction.detector_from_weights`: local, PatchDiff or an auto-encoder's
    reconstruction error.
    """
    from core.detect.reconstruction import detector_from_weights

    return detector_from_weights(weights)


def detect(
    image: np.ndarray,
    rail_mask: np.ndarray | None = None,
    weights: str | os.PathLike | LocalDetector = DEFAULT_DETECTOR,
    density_kernel: int | None = None,
    threshold: float | None = None,
    progress: Progress | None = None,
) -> DetectionResult:
    """Score an image and localise obstacles.

    Args:
        image: (H, W, 3) uint8 RGB, a crop or a full frame.
        rail_mask: (H, W) {0, 1}; None -> proposed by the rail-mask network.
        weights: shipped name, ``.safetensors`` path, or an already built LocalDetector.
        density_kernel: K_d (odd px); None -> the card's default.
        threshold: θ in [0, 1); None -> the card's default.
        progress: progress(done, total) while scoring.

    Returns:
        DetectionResult.
    """
    if isinstance(weights, LocalDetector):
        detector = weights
    else:
        detector = load_detector(os.fspath(weights))
    k = detector.default_kernel if density_kernel is None else check_kernel(density_kernel)
    t = detector.default_threshold if threshold is None else check_threshold(threshold)
    score = detector.score(image, rail_mask, progress)
    loc = localise_score(score, k, t)
    name = detector.name or (weights if isinstance(weights, str) else "")
    return DetectionResult(score, loc, k, t, str(name))
