"""PascalVOC 2012 object instances as RGBA cut-outs (the seed's FishyRails obstacle source, §1.4).

Layout (``root`` may be ``VOCdevkit``, ``VOCdevkit/VOC2012`` or any folder holding these):
    SegmentationClass/NAME.png    palette PNG, class index per pixel (255 = boundary / void)
    SegmentationObject/NAME.png   palette PNG, instance index per pixel (255 = boundary / void)
    Annotations/NAME.xml          objects: name, bndbox (1-based, inclusive), truncated, difficult
    JPEGImages/NAME.jpg

For every instance of an allowed class the seed keeps one cut-out unless the XML object whose box is
closest to the instance's tight box (mean squared difference of the four coordinates) is truncated
or difficult, or the instance is too small (tight box narrower *and* lower than 50 px).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

VOC_CLASSES = (
    "background",
    "aeroplane",
    "bicycle",
    "bird",
    "boat",
    "bottle",
    "bus",
    "car",
    "cat",
    "chair",
    "cow",
    "diningtable",
    "dog",
    "horse",
    "motorbike",
    "person",
    "pottedplant",
    "sheep",
    "sofa",
    "train",
    "tvmonitor",
)
# Seed: classes 2, 6-15, 17-20; aeroplane, bird, boat, bottle and pottedplant are excluded
# (and id 0, the background, is no object).
EXCLUDED_CLASSES = ("background", "aeroplane", "bird", "boat", "bottle", "pottedplant")
ALLOWED_CLASSES = tuple(c for c in VOC_CLASSES if c not in EXCLUDED_CLASSES)
MIN_SIZE_PX = 50
CROP_MARGIN_PX = 5


@dataclass(frozen=True)
class VocObject:
    """One kept instance.

    Attributes:
        rgba: (h, w, 4) uint8, cut to the tight box plus a 5 px margin; alpha 255 on the instance.
        category: VOC class name.
        image_id: VOC image name (e.g. "2007_000032").
        instance_id: index in SegmentationObject.
        box: tight (left, top, right, bottom) in the source image, exclusive.
    """

    rgba: np.ndarray
    category: str
    image_id: str
    instance_id: int
    box: tuple[int, int, int, int]


@dataclass(frozen=True)
class VocAnnotation:
    name: str
    box: tuple[int, int, int, int]  # (xmin, ymin, xmax, ymax) as written in the XML
    truncated: bool
    difficult: bool


def find_voc_root(root: str | Path) -> Path:
    """The folder holding SegmentationObject/ (root itself, root/VOC2012 or root/VOCdevkit/VOC2012).

    Raises:
        FileNotFoundError: none of them has the four VOC folders.
    """
    base = Path(root)
    for candidate in (base, base / "VOC2012", base / "VOCdevkit" / "VOC2012"):
        needed = ("SegmentationClass", "SegmentationObject", "Annotations", "JPEGImages")
        if all((candidate / n).is_dir() for n in needed):
            return candidate
    raise FileNotFoundError(
        f"{base}: not a PascalVOC 2012 folder; expected SegmentationClass/, SegmentationObject/, "
        "Annotations/ and JPEGImages/ in it, in VOC2012/ or in VOCdevkit/VOC2012/"
    )


def read_annotations(path: str | Path) -> list[VocAnnotation]:
    """Parse a VOC XML file into its objects.

    Raises:
        ValueError: not XML, or an object without name/bndbox.
    """
    try:
        tree = ET.parse(path)
    except (ET.ParseError, OSError) as err:
        raise ValueError(f"{path}: not a readable VOC annotation ({err})") from err
    out = []
    for obj in tree.getroot().iter("object"):
        name = obj.findtext("name")
        bb = obj.find("bndbox")
        if name is None or bb is None:
            raise ValueError(f"{path}: an <object> lacks <name> or <bndbox>")
        try:
            box = tuple(int(float(bb.findtext(k, "nan"))) for k in ("xmin", "ymin", "xmax", "ymax"))
        except ValueError as err:
            raise ValueError(f"{path}: bad <bndbox> in object {name!r}") from err
        out.append(
            VocAnnotation(
                name.strip(),
                box,  # type: ignore[arg-type]
                obj.findtext("truncated", "0").strip() == "1",
                obj.findtext("difficult", "0").strip() == "1",
            )
        )
    return out


def _closest(annotations: list[VocAnnotation], box: tuple[int, int, int, int]) -> VocAnnotation:
    # The seed compares the mask's tight box (inclusive) with XML boxes by mean squared difference.
    ref = np.asarray(box, np.float64)
    errors = [float(np.mean((np.asarray(a.box, np.float64) - ref) ** 2)) for a in annotations]
    return annotations[int(np.argmin(errors))]


def image_objects(
    root: Path, image_id: str, *, classes: tuple[str, ...] = ALLOWED_CLASSES
) -> list[VocObject]:
    """The kept instances of one VOC image (see the module docstring for the rules)."""
    from core.io.images import ImageError, read_image, read_label

    class_map = read_label(root / "SegmentationClass" / f"{image_id}.png")
    object_map = read_label(root / "SegmentationObject" / f"{image_id}.png")
    jpeg = root / "JPEGImages" / f"{image_id}.jpg"
    image = read_image(jpeg)
    if class_map.shape != object_map.shape or class_map.shape != image.shape[:2]:
        raise ImageError(
            f"{image_id}: SegmentationClass {class_map.shape}, SegmentationObject "
            f"{object_map.shape} and JPEG {image.shape[:2]} sizes differ"
        )
    xml = root / "Annotations" / f"{image_id}.xml"
    annotations = read_annotations(xml) if xml.exists() else []
    out = []
    for instance in np.unique(object_map):
        if instance in (0, 255):
            continue
        inside = object_map == instance
        classes_here = class_map[inside]
        classes_here = classes_here[classes_here < len(VOC_CLASSES)]
        if len(classes_here) == 0:
            continue
        category = VOC_CLASSES[int(np.bincount(classes_here).argmax())]
        if category not in classes:
            continue
        ys, xs = np.nonzero(inside)
        x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())
        if (x1 - x0 + 1) < MIN_SIZE_PX and (y1 - y0 + 1) < MIN_SIZE_PX:
            continue
        if annotations:
            # XML boxes are 1-based inclusive; the mask's are 0-based.
            nearest = _closest(annotations, (x0 + 1, y0 + 1, x1 + 1, y1 + 1))
            if nearest.truncated or nearest.difficult:
                continue
        h, w = inside.shape
        cl, ct = max(x0 - CROP_MARGIN_PX, 0), max(y0 - CROP_MARGIN_PX, 0)
        cr, cb = min(x1 + 1 + CROP_MARGIN_PX, w), min(y1 + 1 + CROP_MARGIN_PX, h)
        rgba = np.dstack([image[ct:cb, cl:cr], inside[ct:cb, cl:cr].astype(np.uint8) * 255])
        out.append(
            VocObject(
                np.ascontiguousarray(rgba),
                category,
                image_id,
                int(instance),
                (x0, y0, x1 + 1, y1 + 1),
            )
        )
    return out


def iter_voc_objects(
    root: str | Path, *, classes: tuple[str, ...] = ALLOWED_CLASSES
) -> Iterator[VocObject]:
    """Stream the kept instances of every image listed in SegmentationClass/, in name order."""
    base = find_voc_root(root)
    unknown = set(classes) - set(VOC_CLASSES)
    if unknown:
        raise ValueError(f"unknown VOC classes {sorted(unknown)}; known: {VOC_CLASSES[1:]}")
    for png in sorted((base / "SegmentationClass").glob("*.png")):
        if not (base / "SegmentationObject" / png.name).exists():
            continue
        yield from image_objects(base, png.stem, classes=classes)
