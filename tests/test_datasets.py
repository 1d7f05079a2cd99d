"""Pascal VOC / COCO loaders: sample folders load with the right boxes, bad files fail with
messages that name the file and the fault."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from alpha_n_daemon.detection.training.datasets import (
    DatasetError,
    Sample,
    load_coco,
    load_detection_dataset,
    load_voc,
    parse_voc_xml,
    write_voc_xml,
)

DATA = Path(__file__).parent / "data"
VOC_DIR = DATA / "voc_sample"
COCO_JSON = DATA / "coco_sample" / "annotations.json"
COCO_IMAGES = DATA / "coco_sample" / "images"


# ----------------------------------------------------------------------------- VOC


def test_voc_sample_boxes_labels_difficult() -> None:
    samples = load_voc(VOC_DIR)
    assert [s.image_id for s in samples] == ["img_a", "img_b"]
    a = samples[0]
    assert a.labels == ["box", "chair"]
    # The file holds 1-based inclusive pixels (3, 4, 12, 20): continuous [2, 12] x [3, 20].
    np.testing.assert_array_equal(a.boxes, np.array([[2, 3, 12, 20], [20, 5, 38, 29]], np.float32))
    assert a.boxes.dtype == np.float32
    assert a.difficult.tolist() == [False, True]
    assert (a.width, a.height) == (40, 30)
    assert a.image_path == VOC_DIR / "JPEGImages" / "img_a.jpg"
    assert a.load_image().shape == (30, 40, 3)
    assert np.isnan(a.distances).all()


def test_voc_class_filter_map_and_difficult() -> None:
    with pytest.raises(DatasetError, match=r"img_b\.xml object 0.*unknown class 'person'"):
        load_voc(VOC_DIR, classes=["box", "chair"])
    skipped = load_voc(VOC_DIR, classes=["box", "chair"], unknown="skip")
    assert skipped[1].labels == []
    assert skipped[1].boxes.shape == (0, 4)
    mapped = load_voc(
        VOC_DIR, classes=["box", "chair", "person_legs"], class_map={"person": "person_legs"}
    )
    assert mapped[1].labels == ["person_legs"]
    dropped = load_voc(VOC_DIR, class_map={"chair": None})
    assert dropped[0].labels == ["box"]
    easy = load_voc(VOC_DIR, keep_difficult=False)
    assert easy[0].labels == ["box"] and not easy[0].difficult.any()


def test_voc_flat_folder_and_image_set(tmp_path: Path) -> None:
    flat = tmp_path / "flat"
    flat.mkdir()
    for f in (VOC_DIR / "Annotations").glob("*.xml"):
        shutil.copy(f, flat)
    for f in (VOC_DIR / "JPEGImages").glob("*.jpg"):
        shutil.copy(f, flat)
    samples = load_voc(flat)
    assert [s.image_path for s in samples] == [flat / "img_a.jpg", flat / "img_b.jpg"]
    full = tmp_path / "full"
    shutil.copytree(VOC_DIR, full)
    (full / "ImageSets" / "Main").mkdir(parents=True)
    (full / "ImageSets" / "Main" / "val.txt").write_text("img_b\n")
    assert [s.image_id for s in load_voc(full, image_set="val")] == ["img_b"]
    assert [s.image_id for s in load_detection_dataset(full)] == ["img_a", "img_b"]


def _voc(tmp_path: Path, body: str, name: str = "bad.xml", image: bool = True) -> Path:
    if image:
        shutil.copy(VOC_DIR / "JPEGImages" / "img_a.jpg", tmp_path / "img.jpg")
    p = tmp_path / name
    p.write_text(body)
    return p


def _obj(
    xmin: str = "2", ymin: str = "2", xmax: str = "10", ymax: str = "10", name: str = "box"
) -> str:
    return (f"<object><name>{name}</name><bndbox><xmin>{xmin}</xmin><ymin>{ymin}</ymin>"
            f"<xmax>{xmax}</xmax><ymax>{ymax}</ymax></bndbox></object>")


def _doc(objects: str) -> str:
    return (f"<annotation><filename>img.jpg</filename><size><width>40</width><height>30</height>"
            f"</size>{objects}</annotation>")


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("<annotation><filename>img.jpg</filename>", r"bad\.xml: malformed XML"),
        ("<notvoc/>", r"bad\.xml: root element is <notvoc>"),
        (
            _doc("<object><name>box</name></object>"),
            r"bad\.xml object 0 \('box'\): missing <bndbox>",
        ),
        (_doc(_obj(xmin="two")), r"bad\.xml object 0: <xmin> is not a number: 'two'"),
        (_doc(_obj(xmax="60")), r"bad\.xml object 0 \('box'\): box .* outside the 40x30 image"),
        (_doc(_obj(xmin="12", xmax="10")), r"bad\.xml object 0 \('box'\): empty or inverted box"),
        (_doc("<object><bndbox/></object>"), r"bad\.xml object 0: missing <name>"),
    ],
)
def test_voc_malformed_files_name_file_and_fault(tmp_path: Path, body: str, message: str) -> None:
    with pytest.raises(DatasetError, match=message):
        parse_voc_xml(_voc(tmp_path, body))


def test_voc_missing_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.xml: annotation file not found"):
        parse_voc_xml(tmp_path / "nope.xml")
    p = _voc(tmp_path, _doc(_obj()).replace("img.jpg", "gone.jpg"), image=False)
    with pytest.raises(DatasetError, match=r"bad\.xml: image file .*gone\.jpg not found"):
        parse_voc_xml(p)
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(DatasetError, match=r"empty_dir: no \.xml annotation files"):
        load_voc(empty)
    with pytest.raises(DatasetError, match=r"missing_set\.txt: image set list not found"):
        load_voc(VOC_DIR, image_set="missing_set")


def test_voc_box_one_pixel_over_is_clipped(tmp_path: Path) -> None:
    # xmax = width + 1 is a common off-by-one of annotation tools: clipped, not rejected.
    s = parse_voc_xml(_voc(tmp_path, _doc(_obj(xmax="41"))))
    np.testing.assert_allclose(s.boxes, [[1, 1, 40, 10]])


def test_voc_write_read_round_trip(tmp_path: Path) -> None:
    shutil.copy(VOC_DIR / "JPEGImages" / "img_a.jpg", tmp_path / "img.jpg")
    boxes = np.array([[0.0, 2.2, 10.6, 29.9], [5.0, 5.0, 40.0, 30.0]], np.float32)
    write_voc_xml(tmp_path / "img.xml", filename="img.jpg", width=40, height=30, boxes=boxes,
                  labels=["bag", "cone"], difficult=[False, True], distances=[1.25, float("nan")],
                  path_blocked=True)
    s = parse_voc_xml(tmp_path / "img.xml")
    assert s.labels == ["bag", "cone"]
    np.testing.assert_array_equal(s.boxes, np.round(boxes))
    assert s.difficult.tolist() == [False, True]
    np.testing.assert_allclose(s.distances[0], 1.25)
    assert np.isnan(s.distances[1])
    assert s.meta == {"path_blocked": True}


# ----------------------------------------------------------------------------- COCO


def test_coco_sample_boxes_names_crowd_and_empty_images() -> None:
    samples = load_coco(COCO_JSON, COCO_IMAGES)
    assert [s.image_id for s in samples] == ["1", "2", "7"]
    s1, s2, s3 = samples
    assert s1.labels == ["box", "bin"]
    np.testing.assert_allclose(s1.boxes, [[2, 3, 12, 20], [20.5, 4, 28.5, 13.5]])
    assert s2.labels == ["chair"]  # the crowd region is dropped
    assert s3.labels == [] and s3.boxes.shape == (0, 4)
    assert s1.image_path == COCO_IMAGES / "c1.png"
    assert (s1.width, s1.height) == (40, 30)
    crowd = load_coco(COCO_JSON, COCO_IMAGES, include_crowd=True)[1]
    assert crowd.labels == ["chair", "box"]
    assert crowd.difficult.tolist() == [False, True]
    only_box = load_coco(COCO_JSON, COCO_IMAGES, classes=["box"], unknown="skip")
    assert [s.labels for s in only_box] == [["box"], [], []]


def test_coco_image_dir_and_dispatch() -> None:
    samples = load_detection_dataset(COCO_JSON, image_dir=COCO_IMAGES)
    assert samples[0].image_path == COCO_IMAGES / "c1.png"
    assert samples[0].load_image().shape == (30, 40, 3)
    # Default image dir is the JSON's own folder, where the images are not.
    with pytest.raises(DatasetError, match=r"images\[0\]: image file .*c1\.png not found"):
        load_coco(COCO_JSON)


def _coco(tmp_path: Path, data: object | str) -> Path:
    p = tmp_path / "inst.json"
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def _good() -> dict:
    return {
        "images": [{"id": 1, "file_name": "a.png", "width": 40, "height": 30}],
        "categories": [{"id": 1, "name": "box"}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 2, 3, 4]}],
    }


def _ann(**changes: object) -> Callable[[dict], object]:
    """A mutation that changes fields of the first annotation."""
    return lambda d: d["annotations"][0].update(changes)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("categories"), r"inst\.json: missing 'categories'"),
        (_ann(image_id=9), r"annotations\[0\]: image_id 9 is not in 'images'"),
        (_ann(category_id=4), r"annotations\[0\]: category_id 4 is not in 'categories'"),
        (_ann(bbox=[1, 2, 3]), r"annotations\[0\]: bbox must be 4 numbers"),
        (_ann(bbox=[30, 2, 20, 4]), r"annotations\[0\] \('box'\): box .* outside the 40x30 image"),
        (_ann(bbox=[1, 2, 0, 4]), r"annotations\[0\] \('box'\): empty or inverted box"),
        (lambda d: d["images"].append(dict(d["images"][0])), r"images\[1\]: duplicate image id 1"),
        (lambda d: d["images"][0].update(width="40"), r"images\[0\]: 'width' must be int"),
        (
            lambda d: d["categories"][0].update(name="cat"),
            r"annotations\[0\] \('cat'\): unknown class 'cat'",
        ),
    ],
)
def test_coco_malformed_files_name_file_and_fault(
    tmp_path: Path, mutate: Callable[[dict], object], message: str
) -> None:
    data = _good()
    mutate(data)
    with pytest.raises(DatasetError, match=message):
        load_coco(_coco(tmp_path, data), classes=["box"], check_images=False)


def test_coco_bad_json_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"inst\.json: malformed JSON at line 2 column"):
        load_coco(_coco(tmp_path, '{"images": [],\n "annotations": ]}'))
    with pytest.raises(DatasetError, match=r"inst\.json: top level must be an object"):
        load_coco(_coco(tmp_path, "[1, 2]"))
    with pytest.raises(DatasetError, match="COCO annotation file not found"):
        load_coco(tmp_path / "missing.json")


def test_sample_validates_shapes() -> None:
    with pytest.raises(ValueError, match="boxes shape"):
        Sample(
            boxes=np.zeros((2, 4), np.float32), labels=["a"], difficult=np.zeros(1, bool),
            image_path=Path("x"),
        )
    with pytest.raises(ValueError, match="needs an image or an image_path"):
        Sample(boxes=np.zeros((0, 4), np.float32), labels=[], difficult=np.zeros(0, bool))
    with pytest.raises(DatasetError, match="cannot read image"):
        Sample(boxes=np.zeros((0, 4), np.float32), labels=[], difficult=np.zeros(0, bool),
               image_path=Path("/nonexistent.png")).load_image()
