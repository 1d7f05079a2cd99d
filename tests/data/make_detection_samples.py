"""Write the tiny VOC and COCO sample datasets used by tests/test_datasets.py.

Run from the repository root: `.venv/bin/python tests/data/make_detection_samples.py`.
The images are 40 x 30 coloured rectangles; the annotations match them.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).parent


def _image(seed: int, rects: list[tuple[int, int, int, int]]) -> np.ndarray:
    img = np.full((30, 40, 3), 200, np.uint8)
    rng = np.random.default_rng(seed)
    for x1, y1, x2, y2 in rects:  # continuous coordinates, pixels x1..x2-1
        img[y1:y2, x1:x2] = rng.integers(0, 160, 3)
    return img


VOC_XML = """<annotation>
  <folder>JPEGImages</folder>
  <filename>{name}</filename>
  <size><width>40</width><height>30</height><depth>3</depth></size>
{objects}</annotation>
"""
VOC_OBJ = """  <object>
    <name>{label}</name>
    <difficult>{difficult}</difficult>
    <bndbox><xmin>{xmin}</xmin><ymin>{ymin}</ymin><xmax>{xmax}</xmax><ymax>{ymax}</ymax></bndbox>
  </object>
"""

# (image name, [(label, x1, y1, x2, y2, difficult)]) in continuous coordinates.
VOC = [
    ("img_a.jpg", [("box", 2, 3, 12, 20, 0), ("chair", 20, 5, 38, 29, 1)]),
    ("img_b.jpg", [("person", 5, 1, 15, 30, 0)]),
]
COCO_IMAGES = [(1, "c1.png"), (2, "c2.png"), (7, "c3.png")]
COCO_CATS = [(1, "box"), (3, "chair"), (5, "bin")]
COCO_ANNS = [  # (id, image id, category id, [x, y, w, h], iscrowd)
    (10, 1, 1, [2.0, 3.0, 10.0, 17.0], 0),
    (11, 1, 5, [20.5, 4.0, 8.0, 9.5], 0),
    (12, 2, 3, [0.0, 0.0, 40.0, 30.0], 0),
    (13, 2, 1, [30.0, 20.0, 5.0, 5.0], 1),
]


def main() -> None:
    voc = HERE / "voc_sample"
    (voc / "Annotations").mkdir(parents=True, exist_ok=True)
    (voc / "JPEGImages").mkdir(parents=True, exist_ok=True)
    for k, (name, objs) in enumerate(VOC):
        cv2.imwrite(str(voc / "JPEGImages" / name), _image(k, [o[1:5] for o in objs]),
                    [cv2.IMWRITE_JPEG_QUALITY, 80])
        body = "".join(VOC_OBJ.format(label=o[0], xmin=o[1] + 1, ymin=o[2] + 1, xmax=o[3],
                                      ymax=o[4], difficult=o[5]) for o in objs)
        xml_path = voc / "Annotations" / (Path(name).stem + ".xml")
        xml_path.write_text(VOC_XML.format(name=name, objects=body))
    coco = HERE / "coco_sample"
    (coco / "images").mkdir(parents=True, exist_ok=True)
    for iid, name in COCO_IMAGES:
        rects = []
        for a in COCO_ANNS:
            if a[1] == iid:
                x, y, w, h = a[3]
                rects.append(tuple(int(round(v)) for v in (x, y, x + w, y + h)))
        cv2.imwrite(str(coco / "images" / name), _image(iid, rects))
    data = {
        "images": [{"id": i, "file_name": n, "width": 40, "height": 30} for i, n in COCO_IMAGES],
        "categories": [{"id": i, "name": n} for i, n in COCO_CATS],
        "annotations": [{"id": a, "image_id": i, "category_id": c, "bbox": b, "iscrowd": cr,
                         "area": b[2] * b[3]} for a, i, c, b, cr in COCO_ANNS],
    }
    (coco / "annotations.json").write_text(json.dumps(data, indent=1))


if __name__ == "__main__":
    main()
