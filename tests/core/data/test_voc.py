import numpy as np
import pytest
from PIL import Image

from core.data.voc import find_voc_root, iter_voc_objects, read_annotations


def _palette_png(path, arr):
    img = Image.new("P", (arr.shape[1], arr.shape[0]))
    img.putpalette([v for i in range(256) for v in (i, i, i)])
    img.frombytes(arr.astype(np.uint8).tobytes())
    img.save(path)


XML = """<annotation><filename>img1.jpg</filename>
<object><name>cow</name><truncated>{cow_trunc}</truncated><difficult>0</difficult>
<bndbox><xmin>11</xmin><ymin>21</ymin><xmax>70</xmax><ymax>90</ymax></bndbox></object>
<object><name>bird</name><truncated>0</truncated><difficult>0</difficult>
<bndbox><xmin>81</xmin><ymin>11</ymin><xmax>110</xmax><ymax>40</ymax></bndbox></object>
<object><name>person</name><truncated>0</truncated><difficult>0</difficult>
<bndbox><xmin>81</xmin><ymin>81</ymin><xmax>100</xmax><ymax>100</ymax></bndbox></object>
</annotation>"""


def make_voc(root, cow_trunc=0):
    base = root / "VOCdevkit" / "VOC2012"
    for sub in ("SegmentationClass", "SegmentationObject", "Annotations", "JPEGImages"):
        (base / sub).mkdir(parents=True)
    classes = np.zeros((120, 120), np.uint8)
    objects = np.zeros((120, 120), np.uint8)
    classes[20:90, 10:70], objects[20:90, 10:70] = 10, 1  # cow, 60 x 70: kept
    classes[10:40, 80:110], objects[10:40, 80:110] = 3, 2  # bird: class not allowed
    classes[80:100, 80:100], objects[80:100, 80:100] = 15, 3  # person, 20 x 20: too small
    objects[19, 10:70] = 255  # boundary pixels are void
    _palette_png(base / "SegmentationClass" / "img1.png", classes)
    _palette_png(base / "SegmentationObject" / "img1.png", objects)
    Image.fromarray(np.full((120, 120, 3), 128, np.uint8)).save(base / "JPEGImages" / "img1.jpg")
    (base / "Annotations" / "img1.xml").write_text(XML.format(cow_trunc=cow_trunc))
    return root


def test_keeps_only_allowed_large_untruncated_objects(tmp_path):
    objs = list(iter_voc_objects(make_voc(tmp_path)))
    assert [(o.category, o.instance_id) for o in objs] == [("cow", 1)]
    cow = objs[0]
    assert cow.box == (10, 20, 70, 90)
    assert cow.rgba.shape == (80, 70, 4)  # tight box + 5 px margin
    assert cow.rgba[..., 3].max() == 255 and cow.rgba[..., 3].sum() == 255 * 60 * 70


def test_truncated_objects_are_rejected(tmp_path):
    assert list(iter_voc_objects(make_voc(tmp_path, cow_trunc=1))) == []


def test_layout_and_xml_errors(tmp_path):
    make_voc(tmp_path)
    assert find_voc_root(tmp_path).name == "VOC2012"
    with pytest.raises(FileNotFoundError, match="PascalVOC"):
        find_voc_root(tmp_path / "nothing")
    bad = tmp_path / "bad.xml"
    bad.write_text("<annotation><object><name>cow</name></object>")
    with pytest.raises(ValueError, match="VOC annotation"):
        read_annotations(bad)


def test_allowed_classes_are_the_seeds_fifteen():
    from core.data.voc import ALLOWED_CLASSES

    assert ALLOWED_CLASSES == (
        "bicycle", "bus", "car", "cat", "chair", "cow", "diningtable", "dog",
        "horse", "motorbike", "person", "sheep", "sofa", "train", "tvmonitor",
    )  # fmt: skip
