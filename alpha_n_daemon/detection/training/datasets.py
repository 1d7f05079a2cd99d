"""Detection datasets on disk: Pascal VOC XML and COCO JSON, read into one `Sample` record.

Box convention everywhere in alpha-n: float x1, y1, x2, y2 in continuous pixel coordinates
(pixel (i, j) covers [i, i+1) x [j, j+1), the image spans [0, W] x [0, H]).

- VOC stores 1-based inclusive pixel indices: pixel columns xmin..xmax are the box, so it
  covers [xmin - 1, xmax] in our frame. The writer does the inverse (rounding to whole
  pixels, as VOC files hold integers).
- COCO stores [x, y, width, height] already in continuous 0-based coordinates.

Errors raise `DatasetError` naming the file (and object) and what is wrong. Boxes that stick
out of the image by at most `box_tolerance_px` are clipped (annotation tools often write
xmax = width + 1); beyond that they are errors, as are empty or inverted boxes.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
UnknownPolicy = Literal["error", "skip"]


class DatasetError(ValueError):
    """A dataset file is missing, malformed or inconsistent; the message names the file."""


@dataclass(frozen=True, eq=False)
class Sample:
    """One annotated image. `image` is set for in-memory samples (synthetic), otherwise
    `image_path`; `load_image()` gives the BGR uint8 array either way.

    `distances` holds per-object ground-truth distances (m) when the source had them
    (synthetic data), else NaN. `meta` carries source-specific extras (e.g. `path_blocked`).
    """

    boxes: np.ndarray  # float32 (N, 4) x1 y1 x2 y2
    labels: list[str]
    difficult: np.ndarray  # bool (N,)
    image_path: Path | None = None
    image: np.ndarray | None = None
    width: int | None = None
    height: int | None = None
    image_id: str = ""
    distances: np.ndarray | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.labels)
        if self.boxes.shape != (n, 4):
            raise ValueError(
                f"Sample {self.image_id!r}: boxes shape {self.boxes.shape}, {n} labels"
            )
        if self.difficult.shape != (n,):
            raise ValueError(
                f"Sample {self.image_id!r}: difficult shape {self.difficult.shape}, {n} labels"
            )
        if self.image is None and self.image_path is None:
            raise ValueError(f"Sample {self.image_id!r}: needs an image or an image_path")

    def __len__(self) -> int:
        return len(self.labels)

    def load_image(self) -> np.ndarray:
        """The image as HxWx3 uint8 BGR (read from disk when not in memory)."""
        if self.image is not None:
            return self.image
        assert self.image_path is not None
        img = cv2.imread(str(self.image_path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{self.image_path}: cannot read image (missing or not an image)")
        return img


# ----------------------------------------------------------------------------- shared checks


def _map_label(
    name: str,
    classes: Collection[str] | None,
    class_map: Mapping[str, str | None] | None,
    unknown: UnknownPolicy,
    where: str,
) -> str | None:
    """Apply the class mapping and filter; None means drop the object."""
    if class_map is not None and name in class_map:
        mapped = class_map[name]
        if mapped is None:
            return None
        name = mapped
    if classes is not None and name not in classes:
        if unknown == "skip":
            return None
        raise DatasetError(
            f"{where}: unknown class {name!r}; expected one of {sorted(classes)} "
            "(map it with class_map, or pass unknown='skip')"
        )
    return name


def _check_box(
    x1: float, y1: float, x2: float, y2: float, width: int | None, height: int | None,
    tol: float, where: str,
) -> tuple[float, float, float, float]:
    vals = (x1, y1, x2, y2)
    if not all(math.isfinite(v) for v in vals):
        raise DatasetError(f"{where}: box {vals} has a non-finite coordinate")
    if x2 <= x1 or y2 <= y1:
        raise DatasetError(f"{where}: empty or inverted box x1={x1} y1={y1} x2={x2} y2={y2}")
    if width is not None and height is not None:
        if x1 < -tol or y1 < -tol or x2 > width + tol or y2 > height + tol:
            raise DatasetError(
                f"{where}: box x1={x1} y1={y1} x2={x2} y2={y2} lies outside the "
                f"{width}x{height} image (tolerance {tol} px)"
            )
        x1, y1 = max(0.0, x1), max(0.0, y1)
        x2, y2 = min(float(width), x2), min(float(height), y2)
        if x2 <= x1 or y2 <= y1:
            raise DatasetError(f"{where}: box is empty once clipped to the {width}x{height} image")
    return x1, y1, x2, y2


def _check_unknown_policy(unknown: str) -> None:
    if unknown not in ("error", "skip"):
        raise ValueError(f"unknown must be 'error' or 'skip', got {unknown!r}")


# ----------------------------------------------------------------------------- Pascal VOC


def _text(el: ET.Element, tag: str, where: str, required: bool = True) -> str | None:
    child = el.find(tag)
    if child is None or child.text is None or not child.text.strip():
        if required:
            raise DatasetError(f"{where}: missing <{tag}>")
        return None
    return child.text.strip()


def _number(el: ET.Element, tag: str, where: str) -> float:
    raw = _text(el, tag, where)
    assert raw is not None
    try:
        return float(raw)
    except ValueError:
        raise DatasetError(f"{where}: <{tag}> is not a number: {raw!r}") from None


def parse_voc_xml(
    xml_path: str | Path,
    image_dir: str | Path | None = None,
    *,
    classes: Collection[str] | None = None,
    class_map: Mapping[str, str | None] | None = None,
    unknown: UnknownPolicy = "error",
    box_tolerance_px: float = 1.0,
    check_image: bool = True,
) -> Sample:
    """Read one VOC annotation file. The image is `<filename>` in `image_dir` (default: the
    XML's folder)."""
    _check_unknown_policy(unknown)
    path = Path(xml_path)
    if not path.is_file():
        raise DatasetError(f"{path}: annotation file not found")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise DatasetError(f"{path}: malformed XML: {e}") from None
    if root.tag != "annotation":
        raise DatasetError(f"{path}: root element is <{root.tag}>, expected <annotation>")
    where = str(path)
    img_dir = Path(image_dir) if image_dir is not None else path.parent
    filename = _text(root, "filename", where, required=False)
    image_path = img_dir / filename if filename else _find_image(img_dir, path.stem)
    if check_image and (image_path is None or not image_path.is_file()):
        shown = image_path if image_path is not None else img_dir / (path.stem + ".*")
        raise DatasetError(f"{path}: image file {shown} not found")
    width = height = None
    size = root.find("size")
    if size is not None:
        width = int(_number(size, "width", f"{where} <size>"))
        height = int(_number(size, "height", f"{where} <size>"))
        if width <= 0 or height <= 0:
            raise DatasetError(f"{where}: <size> {width}x{height} is not positive")
    elif check_image and image_path is not None:
        img = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"{path}: no <size> and image {image_path} cannot be read")
        height, width = img.shape[:2]
    boxes, labels, difficult, distances = [], [], [], []
    for k, obj in enumerate(root.findall("object")):
        ow = f"{where} object {k}"
        name = _text(obj, "name", ow)
        assert name is not None
        label = _map_label(name, classes, class_map, unknown, f"{ow} ({name!r})")
        if label is None:
            continue
        bb = obj.find("bndbox")
        if bb is None:
            raise DatasetError(f"{ow} ({name!r}): missing <bndbox>")
        xmin, ymin = _number(bb, "xmin", ow), _number(bb, "ymin", ow)
        xmax, ymax = _number(bb, "xmax", ow), _number(bb, "ymax", ow)
        box = _check_box(
            xmin - 1.0, ymin - 1.0, xmax, ymax, width, height, box_tolerance_px,
            f"{ow} ({name!r})",
        )
        diff_raw = _text(obj, "difficult", ow, required=False)
        if diff_raw not in (None, "0", "1"):
            raise DatasetError(f"{ow}: <difficult> must be 0 or 1, got {diff_raw!r}")
        dist_raw = _text(obj, "distance_m", ow, required=False)
        boxes.append(box)
        labels.append(label)
        difficult.append(diff_raw == "1")
        distances.append(float(dist_raw) if dist_raw is not None else math.nan)
    meta: dict[str, Any] = {}
    extra = root.find("alpha_n")
    if extra is not None:
        pb = _text(extra, "path_blocked", where, required=False)
        if pb is not None:
            meta["path_blocked"] = pb == "1"
    return Sample(
        boxes=np.array(boxes, np.float32).reshape(-1, 4),
        labels=labels,
        difficult=np.array(difficult, bool),
        image_path=image_path,
        width=width,
        height=height,
        image_id=path.stem,
        distances=np.array(distances, np.float32),
        meta=meta,
    )


def _find_image(folder: Path, stem: str) -> Path | None:
    for suffix in IMAGE_SUFFIXES:
        p = folder / (stem + suffix)
        if p.is_file():
            return p
    return None


def load_voc(
    root: str | Path,
    *,
    image_set: str | None = None,
    classes: Collection[str] | None = None,
    class_map: Mapping[str, str | None] | None = None,
    unknown: UnknownPolicy = "error",
    box_tolerance_px: float = 1.0,
    keep_difficult: bool = True,
    check_images: bool = True,
) -> list[Sample]:
    """Load a VOC-style folder: either `Annotations/*.xml` + `JPEGImages/` (optionally
    restricted to the ids in `ImageSets/Main/<image_set>.txt`) or a flat folder holding the
    XML files next to their images. Samples come sorted by id.

    `classes`: allowed class names (after `class_map`); an object of another class is an
    error unless `unknown="skip"`. `class_map` renames classes; mapping to None drops them.
    `keep_difficult=False` drops objects flagged difficult."""
    base = Path(root)
    if not base.is_dir():
        raise DatasetError(f"{base}: VOC dataset folder not found")
    ann_dir = base / "Annotations"
    if ann_dir.is_dir():
        img_dir = base / "JPEGImages"
        if not img_dir.is_dir():
            raise DatasetError(f"{base}: has Annotations/ but no JPEGImages/ folder")
    else:
        ann_dir = img_dir = base
    if image_set is not None:
        list_file = base / "ImageSets" / "Main" / f"{image_set}.txt"
        if not list_file.is_file():
            raise DatasetError(f"{list_file}: image set list not found")
        ids = [ln.split()[0] for ln in list_file.read_text().splitlines() if ln.strip()]
        xmls = [ann_dir / f"{i}.xml" for i in ids]
    else:
        xmls = sorted(ann_dir.glob("*.xml"))
        if not xmls:
            raise DatasetError(f"{ann_dir}: no .xml annotation files")
    samples = []
    for x in xmls:
        s = parse_voc_xml(
            x, img_dir, classes=classes, class_map=class_map, unknown=unknown,
            box_tolerance_px=box_tolerance_px, check_image=check_images,
        )
        if not keep_difficult and s.difficult.any():
            keep = ~s.difficult
            s = Sample(
                boxes=s.boxes[keep], labels=[lb for lb, k in zip(s.labels, keep) if k],
                difficult=s.difficult[keep], image_path=s.image_path, width=s.width,
                height=s.height, image_id=s.image_id,
                distances=None if s.distances is None else s.distances[keep], meta=s.meta,
            )
        samples.append(s)
    return samples


def write_voc_xml(
    path: str | Path,
    *,
    filename: str,
    width: int,
    height: int,
    boxes: np.ndarray,
    labels: Sequence[str],
    difficult: Sequence[bool] | None = None,
    truncated: Sequence[bool] | None = None,
    distances: Sequence[float] | None = None,
    path_blocked: bool | None = None,
    folder: str = "JPEGImages",
) -> None:
    """Write one VOC annotation. Boxes (continuous x1 y1 x2 y2) become 1-based inclusive
    integer pixels: xmin = round(x1) + 1, xmax = round(x2). `distances` and `path_blocked`
    go into extra elements (`<distance_m>`, `<alpha_n><path_blocked>`) that other VOC
    readers ignore."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    if len(labels) != len(boxes):
        raise ValueError(f"write_voc_xml {path}: {len(boxes)} boxes but {len(labels)} labels")
    root = ET.Element("annotation")
    ET.SubElement(root, "folder").text = folder
    ET.SubElement(root, "filename").text = filename
    size = ET.SubElement(root, "size")
    ET.SubElement(size, "width").text = str(int(width))
    ET.SubElement(size, "height").text = str(int(height))
    ET.SubElement(size, "depth").text = "3"
    ET.SubElement(root, "segmented").text = "0"
    for k, (box, label) in enumerate(zip(boxes, labels)):
        obj = ET.SubElement(root, "object")
        ET.SubElement(obj, "name").text = label
        ET.SubElement(obj, "pose").text = "Unspecified"
        trunc = truncated is not None and truncated[k]
        diff = difficult is not None and difficult[k]
        ET.SubElement(obj, "truncated").text = "1" if trunc else "0"
        ET.SubElement(obj, "difficult").text = "1" if diff else "0"
        xmin = int(round(box[0])) + 1
        ymin = int(round(box[1])) + 1
        xmax = max(xmin, int(round(box[2])))
        ymax = max(ymin, int(round(box[3])))
        bb = ET.SubElement(obj, "bndbox")
        for tag, v in (("xmin", xmin), ("ymin", ymin), ("xmax", xmax), ("ymax", ymax)):
            ET.SubElement(bb, tag).text = str(v)
        if distances is not None and math.isfinite(distances[k]):
            ET.SubElement(obj, "distance_m").text = f"{float(distances[k]):.3f}"
    if path_blocked is not None:
        extra = ET.SubElement(root, "alpha_n")
        ET.SubElement(extra, "path_blocked").text = "1" if path_blocked else "0"
    ET.indent(root)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=False)


# ----------------------------------------------------------------------------- COCO


def _require(obj: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(obj, dict) or key not in obj:
        raise DatasetError(f"{where}: missing '{key}'")
    value = obj[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        kind_name = getattr(kind, "__name__", kind)
        raise DatasetError(f"{where}: '{key}' must be {kind_name}, got {value!r}")
    return value


def load_coco(
    annotation_file: str | Path,
    image_dir: str | Path | None = None,
    *,
    classes: Collection[str] | None = None,
    class_map: Mapping[str, str | None] | None = None,
    unknown: UnknownPolicy = "error",
    box_tolerance_px: float = 1.0,
    include_crowd: bool = False,
    check_images: bool = True,
) -> list[Sample]:
    """Load a COCO instances file; images are `file_name` under `image_dir` (default: the
    JSON's folder). Every image listed gives a sample, in file order, including images with
    no annotations. Crowd regions (`iscrowd` = 1) are dropped unless `include_crowd`, which
    keeps them flagged `difficult`. Category names go through `class_map` / `classes` as
    in `load_voc`."""
    _check_unknown_policy(unknown)
    path = Path(annotation_file)
    if not path.is_file():
        raise DatasetError(f"{path}: COCO annotation file not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise DatasetError(
            f"{path}: malformed JSON at line {e.lineno} column {e.colno}: {e.msg}"
        ) from None
    where = str(path)
    if not isinstance(data, dict):
        raise DatasetError(
            f"{where}: top level must be an object with images/annotations/categories"
        )
    images = _require(data, "images", list, where)
    anns = _require(data, "annotations", list, where)
    cats = _require(data, "categories", list, where)
    cat_name: dict[int, str] = {}
    for k, c in enumerate(cats):
        cw = f"{where} categories[{k}]"
        cid = _require(c, "id", int, cw)
        if cid in cat_name:
            raise DatasetError(f"{cw}: duplicate category id {cid}")
        cat_name[cid] = _require(c, "name", str, cw)
    img_dir = Path(image_dir) if image_dir is not None else path.parent
    info: dict[int, tuple[str, int, int]] = {}
    order: list[int] = []
    for k, im in enumerate(images):
        iw = f"{where} images[{k}]"
        iid = _require(im, "id", int, iw)
        if iid in info:
            raise DatasetError(f"{iw}: duplicate image id {iid}")
        fname = _require(im, "file_name", str, iw)
        w, h = _require(im, "width", int, iw), _require(im, "height", int, iw)
        if w <= 0 or h <= 0:
            raise DatasetError(f"{iw}: size {w}x{h} is not positive")
        if check_images and not (img_dir / fname).is_file():
            raise DatasetError(f"{iw}: image file {img_dir / fname} not found")
        info[iid] = (fname, w, h)
        order.append(iid)
    Box = tuple[float, float, float, float]
    per_image: dict[int, list[tuple[Box, str, bool]]] = {i: [] for i in order}
    for k, a in enumerate(anns):
        aw = f"{where} annotations[{k}]"
        iid = _require(a, "image_id", int, aw)
        if iid not in info:
            raise DatasetError(f"{aw}: image_id {iid} is not in 'images'")
        cid = _require(a, "category_id", int, aw)
        if cid not in cat_name:
            raise DatasetError(f"{aw}: category_id {cid} is not in 'categories'")
        crowd = bool(a.get("iscrowd", 0))
        if crowd and not include_crowd:
            continue
        bbox = _require(a, "bbox", list, aw)
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bbox)
        if len(bbox) != 4 or not numeric:
            raise DatasetError(f"{aw}: bbox must be 4 numbers [x, y, width, height], got {bbox!r}")
        label = _map_label(cat_name[cid], classes, class_map, unknown, f"{aw} ({cat_name[cid]!r})")
        if label is None:
            continue
        x, y, bw, bh = (float(v) for v in bbox)
        _, w, h = info[iid]
        box = _check_box(x, y, x + bw, y + bh, w, h, box_tolerance_px, f"{aw} ({cat_name[cid]!r})")
        per_image[iid].append((box, label, crowd))
    samples = []
    for iid in order:
        fname, w, h = info[iid]
        objs = per_image[iid]
        samples.append(Sample(
            boxes=np.array([o[0] for o in objs], np.float32).reshape(-1, 4),
            labels=[o[1] for o in objs],
            difficult=np.array([o[2] for o in objs], bool),
            image_path=img_dir / fname,
            width=w,
            height=h,
            image_id=str(iid),
            distances=np.full(len(objs), np.nan, np.float32),
        ))
    return samples


def load_detection_dataset(path: str | Path, **kwargs: Any) -> list[Sample]:
    """COCO when `path` is a .json file, VOC when it is a folder."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        return load_coco(p, **kwargs)
    return load_voc(p, **kwargs)
