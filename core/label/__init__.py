"""Labelling folders in the seed's folder format: safe versioned saves, edit drafts, exports."""

from core.label.draft import LabelDraft
from core.label.export import (
    coco_dict,
    coco_json,
    decode_rle,
    encode_rle,
    write_coco,
    write_zip,
    zip_bytes,
)
from core.label.store import (
    HISTORY_DIR,
    STATUS_TEXT,
    LabelConflict,
    LabelEntry,
    LabelFolder,
    LoadedSample,
    SampleVersion,
    find_image_folders,
)

__all__ = [
    "HISTORY_DIR",
    "STATUS_TEXT",
    "LabelConflict",
    "LabelDraft",
    "LabelEntry",
    "LabelFolder",
    "LoadedSample",
    "SampleVersion",
    "coco_dict",
    "coco_json",
    "decode_rle",
    "encode_rle",
    "find_image_folders",
    "write_coco",
    "write_zip",
    "zip_bytes",
]
