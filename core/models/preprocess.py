"""uint8 RGB images -> ImageNet-normalised float tensors (seed spec §2.1)."""

from __future__ import annotations

import numpy as np
import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def preprocess(
    image: np.ndarray | torch.Tensor, device: torch.device | str | None = None
) -> torch.Tensor:
    """Scale to [0, 1] and normalise with ImageNet mean and std, channels first.

    Args:
        image: (H, W, 3k) or (B, H, W, 3k) uint8: one RGB image (k = 1), or k RGB images stacked
            on the channel axis (PatchDiff's image ‖ reconstruction, k = 2); numpy or torch.
        device: where the result lives (default: the input tensor's device, or CPU).

    Returns:
        (B, 3k, H, W) float32 tensor, roughly in [-2.1, 2.6].

    Raises:
        ValueError: not uint8, or the channels (last) not a multiple of 3.
    """
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8:
            raise ValueError(f"expected a uint8 image, got {image.dtype}")
        image = np.ascontiguousarray(image)
        # torch.from_numpy shares memory and warns on read-only arrays (e.g. views of a PNG).
        tensor = torch.from_numpy(image if image.flags.writeable else image.copy())
    elif isinstance(image, torch.Tensor):
        if image.dtype != torch.uint8:
            raise ValueError(f"expected a uint8 image tensor, got {image.dtype}")
        tensor = image
    else:
        raise ValueError(f"expected a numpy array or torch tensor, got {type(image).__name__}")
    if tensor.ndim == 3:
        tensor = tensor[None]
    if tensor.ndim != 4 or tensor.shape[-1] == 0 or tensor.shape[-1] % 3:
        raise ValueError(
            f"expected (H, W, 3k) or (B, H, W, 3k) RGB channels last, got {tuple(tensor.shape)}"
        )
    if device is not None:
        tensor = tensor.to(device)
    k = tensor.shape[-1] // 3
    mean = torch.tensor(IMAGENET_MEAN * k, device=tensor.device).view(1, 3 * k, 1, 1) * 255.0
    std = torch.tensor(IMAGENET_STD * k, device=tensor.device).view(1, 3 * k, 1, 1) * 255.0
    # (x / 255 - mean) / std folded into one affine map on the 0-255 values.
    return (tensor.permute(0, 3, 1, 2).float() - mean) / std
