"""Contact sheet of sampled scenes with their rail masks overlaid, for eyeballing the world."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

MASK_COLOUR = np.array([0, 255, 80], np.float32)


def contact_sheet(
    seeds: Sequence[int],
    *,
    columns: int = 8,
    tile: tuple[int, int] = (320, 180),
    overlay_mask: bool = True,
    frame_size: tuple[int, int] = (1920, 1080),
    opacity: float = 0.35,
) -> np.ndarray:
    """Render each seed's scene as a tile and lay the tiles out in a grid.

    Each scene is sampled at `frame_size` and rendered directly at tile resolution (the renderer
    filters by pixel footprint, so this is a faithful thumbnail, not a resized full render).

    Args:
        seeds: scene seeds, laid out row by row.
        columns: tiles per row (>= 1).
        tile: (width, height) of one tile in px.
        overlay_mask: tint rail-mask pixels translucent green.
        frame_size: (width, height) the scenes are sampled at.
        opacity: tint strength in [0, 1].

    Returns:
        (rows * tile_h, columns * tile_w, 3) uint8; unused tiles are black.
    """
    import cv2

    from core.world.render import render
    from core.world.scene import sample_scene

    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    tile_w, tile_h = int(tile[0]), int(tile[1])
    if tile_w < 16 or tile_h < 16:
        raise ValueError(f"tile must be at least 16x16 px, got {tile}")
    if not seeds:
        raise ValueError("contact_sheet needs at least one seed")
    rows = -(-len(seeds) // columns)
    sheet = np.zeros((rows * tile_h, columns * tile_w, 3), np.uint8)
    for k, seed in enumerate(seeds):
        spec = sample_scene(int(seed), width=frame_size[0], height=frame_size[1])
        out = render(spec, out_size=(tile_w, tile_h))
        image = out.image.astype(np.float32)
        if overlay_mask:
            on = out.rail_mask.astype(bool)
            image[on] = (1.0 - opacity) * image[on] + opacity * MASK_COLOUR
        image = np.clip(image, 0, 255).astype(np.uint8)
        label = str(seed)
        scale = max(0.35, tile_h / 360.0)
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        cv2.rectangle(image, (0, 0), (tw + 6, th + 8), (0, 0, 0), -1)
        cv2.putText(
            image,
            label,
            (3, th + 4),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        r, c = divmod(k, columns)
        sheet[r * tile_h : (r + 1) * tile_h, c * tile_w : (c + 1) * tile_w] = image
    return sheet
