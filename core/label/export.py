"""Export a labelled folder: a zip of the folder format, or COCO JSON with RLE masks.

The zip holds every image with the label files beside it (NAME.<ext>, NAME_mask.png,
NAME_obstacle.png, NAME.txt) and nothing else: no ``.history``, no locks, no temp files.

COCO (the "instances" layout, read by pycocotools, Detectron2, mmdet): categories 1 = "rail" and
2 = "obstacle"; one annotation per non-empty mask and category per image (the whole mask, not its
connected parts: the folder format has one obstacle box per image), ``segmentation`` as compressed
RLE ``{"size": [H, W], "counts": str}`` from `pycocotools.mask.encode`, ``bbox`` as COCO's
[x, y, width, height] of the mask, ``iscrowd`` 0. Only images with a rail mask are exported
(an unlabelled image would read as "no rail here").
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from core.label.store import LABEL_FILES, LabelFolder

CATEGORIES = (
    {"id": 1, "name": "rail", "supercategory": "track"},
    {"id": 2, "name": "obstacle", "supercategory": "obstacle"},
)
RAIL_CATEGORY = 1
OBSTACLE_CATEGORY = 2


def encode_rle(mask: np.ndarray) -> dict[str, Any]:
    """COCO compressed RLE of a (H, W) 0/1 mask, JSON-ready: ``{"size": [H, W], "counts": str}``."""
    from pycocotools import mask as mask_util

    rle = mask_util.encode(np.asfortranarray((np.asarray(mask) > 0).astype(np.uint8)))
    return {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}


def decode_rle(rle: dict[str, Any]) -> np.ndarray:
    """The (H, W) uint8 {0, 1} mask of an `encode_rle` dict (counts as str or bytes)."""
    from pycocotools import mask as mask_util

    counts = rle["counts"]
    if isinstance(counts, str):
        counts = counts.encode("ascii")
    raw = {"size": list(rle["size"]), "counts": counts}
    return np.ascontiguousarray(mask_util.decode(raw), dtype=np.uint8)


def export_members(folder: LabelFolder) -> list[tuple[str, Path]]:
    """(name in the archive, file) for every image and its existing label files, sorted."""
    members = []
    for name, image_path in folder.image_paths().items():
        members.append((image_path.name, image_path))
        for suffix in LABEL_FILES:
            path = folder.label_path(name, suffix)
            if path.is_file():
                members.append((f"{name}{suffix}", path))
    return members


def zip_bytes(folder: LabelFolder) -> bytes:
    """The folder as a zip (images + masks + txt, no history), in memory."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for arcname, path in export_members(folder):
            # PNG and JPEG are compressed already: store them; deflate the small text files.
            method = zipfile.ZIP_DEFLATED if arcname.endswith(".txt") else zipfile.ZIP_STORED
            archive.write(path, arcname, compress_type=method)
    return buffer.getvalue()


def _annotation(ann_id: int, image_id: int, category: int, mask: np.ndarray) -> dict[str, Any]:
    from pycocotools import mask as mask_util

    rle = encode_rle(mask)
    raw = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
    return {
        "id": ann_id,
        "image_id": image_id,
        "category_id": category,
        "segmentation": rle,
        "area": float(mask_util.area(raw)),
        "bbox": [float(v) for v in mask_util.toBbox(raw)],
        "iscrowd": 0,
    }


def coco_dict(folder: LabelFolder) -> dict[str, Any]:
    """The COCO instances dict of the folder's labelled images (see the module docstring)."""
    images, annotations = [], []
    for entry in folder.entries():
        if not entry.is_labelled:
            continue
        sample = folder.load(entry.name)
        height, width = sample.rail_mask.shape
        image_id = len(images) + 1
        images.append(
            {"id": image_id, "file_name": entry.image_path.name, "width": width, "height": height}
        )
        for category, mask in (
            (RAIL_CATEGORY, sample.rail_mask),
            (OBSTACLE_CATEGORY, sample.obstacle_mask),
        ):
            if mask.any():
                annotations.append(_annotation(len(annotations) + 1, image_id, category, mask))
    return {
        "info": {"description": f"RailSight labels of {folder.path.name}", "version": "1.0"},
        "images": images,
        "annotations": annotations,
        "categories": [dict(c) for c in CATEGORIES],
    }


def coco_json(folder: LabelFolder) -> str:
    """`coco_dict` as JSON text."""
    return json.dumps(coco_dict(folder), indent=1)


def write_zip(folder: LabelFolder, out: str | os.PathLike) -> Path:
    """Write the zip export atomically (temp file beside `out`, fsync, rename). Returns `out`."""
    from core.io.images import write_bytes

    return write_bytes(out, zip_bytes(folder))


def write_coco(folder: LabelFolder, out: str | os.PathLike) -> Path:
    """Write the COCO JSON export atomically. Returns `out`."""
    from core.io.images import write_text

    return write_text(out, coco_json(folder))
