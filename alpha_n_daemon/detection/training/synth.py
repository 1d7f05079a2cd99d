"""Synthetic camera data: what the robot's camera would see, with exact ground truth.

The paper trains on NYU Depth V2 and tests on SUN RGB-D (section 5.1); neither can be had
here, so this renders indoor scenes seen from the robot's camera height instead. This
module is the public face of the renderer:

- scene description: `Wall`, `Door`, `Obstacle`, `SceneStyle` (synth_world)
- `render_view(camera, pose, walls, obstacles, style, rng) -> RenderedFrame` (synth_render);
  the daemon's simulated camera calls it with the robot's pose every frame
- `random_scene(rng, classes, style=...)` (synth_scenes) for training scenes, in one of the
  style families of synth_styles ("textured", the default, "flat", "low_light", "degraded")
- `SyntheticDataset` (in memory, sample i depends only on (seed, i)) and
  `generate_dataset` (writes images + Pascal VOC XML that `datasets.load_voc` reads back)
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import cv2
import numpy as np

from alpha_n_daemon.detection.camera_model import CameraModel, Pose2D
from alpha_n_daemon.detection.classes import CORNER_CLASS, DOOR_CLASS, OBSTACLE_CLASSES
from alpha_n_daemon.detection.training.datasets import Sample, write_voc_xml
from alpha_n_daemon.detection.training.synth_geometry import distance_to, in_path
from alpha_n_daemon.detection.training.synth_render import RenderedFrame, render_view
from alpha_n_daemon.detection.training.synth_scenes import random_scene, random_style
from alpha_n_daemon.detection.training.synth_styles import (
    DEFAULT_STYLE,
    STYLE_FAMILIES,
    StyleFamily,
    style_families,
)
from alpha_n_daemon.detection.training.synth_world import (
    RENDERABLE_CLASSES,
    Door,
    Obstacle,
    SceneStyle,
    Wall,
)

__all__ = [
    "CORNER_CLASS",
    "DOOR_CLASS",
    "OBSTACLE_CLASSES",
    "RENDERABLE_CLASSES",
    "STYLE_FAMILIES",
    "Door",
    "Obstacle",
    "Pose2D",
    "RenderedFrame",
    "SceneStyle",
    "StyleFamily",
    "SyntheticDataset",
    "Wall",
    "distance_to",
    "generate_dataset",
    "in_path",
    "random_scene",
    "random_style",
    "render_view",
]


def _check_classes(classes: Sequence[str]) -> tuple[str, ...]:
    out = tuple(classes)
    bad = [c for c in out if c not in RENDERABLE_CLASSES]
    if bad or not out:
        raise ValueError(
            f"synthetic classes {bad or '(none)'} not renderable; "
            f"choose from {', '.join(RENDERABLE_CLASSES)}"
        )
    return out


class _SceneOptions(TypedDict):
    """The keyword arguments of `random_scene` that a SyntheticDataset fixes."""

    p_empty: float
    p_in_path: float
    max_obstacles: int
    path_half_width_m: float
    path_length_m: float


@dataclass(frozen=True)
class CameraJitter:
    """Ranges a training scene's camera mounting is drawn from (uniformly), so the model
    does not learn one height and tilt: a robot's camera is rarely mounted as designed."""

    height_m: tuple[float, float] = (0.10, 0.35)
    pitch_deg: tuple[float, float] = (0.0, 15.0)


class SyntheticDataset:
    """`n` random scenes, rendered on demand. Sample i is a pure function of (seed, i) and
    the constructor arguments, so workers can share the work in any order.

    `classes`: what gets placed and annotated (obstacle classes and optionally "door").
    `style`: the look's family, or several: sample i then takes `style[i % len(style)]`
    (the layout of sample i is the same whatever its family).
    Extra `render_kwargs` go to `render_view` (e.g. `min_visible_fraction`).
    """

    def __init__(
        self,
        n: int,
        seed: int = 0,
        classes: Sequence[str] = OBSTACLE_CLASSES,
        image_size: tuple[int, int] = (320, 240),
        camera: CameraModel | None = None,
        *,
        p_empty: float = 0.12,
        p_in_path: float = 0.5,
        max_obstacles: int = 5,
        path_half_width_m: float = 0.25,
        path_length_m: float = 3.0,
        style: StyleFamily | Sequence[StyleFamily] = DEFAULT_STYLE,
        camera_jitter: CameraJitter | None = None,
        **render_kwargs: Any,
    ) -> None:
        if n < 0:
            raise ValueError(f"SyntheticDataset: n must be >= 0, got {n}")
        self.n = n
        self.seed = int(seed)
        self.classes = _check_classes(classes)
        self.styles = style_families(style)
        base = camera if camera is not None else CameraModel.default()
        w, h = image_size
        self.camera = base if (base.width, base.height) == (w, h) else base.with_image_size(w, h)
        self.camera_jitter = camera_jitter
        self.scene_kwargs = _SceneOptions(
            p_empty=p_empty, p_in_path=p_in_path, max_obstacles=max_obstacles,
            path_half_width_m=path_half_width_m, path_length_m=path_length_m,
        )
        self.render_kwargs = dict(
            render_kwargs, path_half_width_m=path_half_width_m, path_length_m=path_length_m
        )

    def __len__(self) -> int:
        return self.n

    def style_of(self, i: int) -> StyleFamily:
        """The style family of sample i."""
        return self.styles[i % len(self.styles)]

    def camera_of(self, i: int) -> CameraModel:
        """The camera of sample i: the dataset's, or with `camera_jitter` its height and
        pitch drawn for that sample (a stream of its own: the layout's and the sensor
        noise's draws are those of the same seed without jitter)."""
        if self.camera_jitter is None:
            return self.camera
        rng = self._rng(i, 2)
        (h_lo, h_hi), (p_lo, p_hi) = self.camera_jitter.height_m, self.camera_jitter.pitch_deg
        config = self.camera.config.model_copy(update={
            "height_m": float(rng.uniform(h_lo, h_hi)),
            "pitch_deg": float(rng.uniform(p_lo, p_hi))})
        return CameraModel(config)

    def scene(self, i: int) -> tuple[Pose2D, list[Wall], list[Obstacle], SceneStyle]:
        """The scene of sample i."""
        self._check_index(i)
        return random_scene(self._rng(i, 0), self.classes, camera=self.camera_of(i),
                            style=self.style_of(i), **self.scene_kwargs)

    def frame(self, i: int) -> RenderedFrame:
        """Sample i with its full ground truth (distances, visibility, path flags)."""
        pose, walls, obstacles, style = self.scene(i)
        return render_view(
            self.camera_of(i), pose, walls, obstacles, style, self._rng(i, 1),
            annotate=self.classes, **self.render_kwargs,
        )

    def __getitem__(self, i: int) -> Sample:
        f = self.frame(i)
        h, w = f.image.shape[:2]
        return Sample(
            boxes=f.boxes,
            labels=f.labels,
            difficult=f.difficult,
            image=f.image,
            width=w,
            height=h,
            image_id=f"synth-{self.seed}-{i:06d}",
            distances=f.distances,
            meta={"path_blocked": f.path_blocked, "truncated": f.truncated,
                  "style": self.style_of(i)},
        )

    def __iter__(self) -> Iterator[Sample]:
        for i in range(self.n):
            yield self[i]

    def _rng(self, i: int, stream: int) -> np.random.Generator:
        # Independent streams per (seed, index, purpose): scene layout vs. sensor noise.
        return np.random.default_rng([self.seed, i, stream])

    def _check_index(self, i: int) -> None:
        if not 0 <= i < self.n:
            raise IndexError(f"SyntheticDataset index {i} out of range 0..{self.n - 1}")


def generate_dataset(
    out_dir: str | Path,
    n_images: int,
    seed: int = 0,
    classes: Sequence[str] = OBSTACLE_CLASSES,
    image_size: tuple[int, int] = (320, 240),
    *,
    image_format: str = "jpg",
    jpeg_quality: int = 92,
    camera: CameraModel | None = None,
    image_set: str = "all",
    **dataset_kwargs: Any,
) -> dict[str, Any]:
    """Render `n_images` samples of `SyntheticDataset(n_images, seed, ...)` into a VOC
    folder: `JPEGImages/<id>.<fmt>`, `Annotations/<id>.xml` and
    `ImageSets/Main/<image_set>.txt`. Returns a summary (counts per class, fraction with
    the path blocked, fraction empty)."""
    if image_format not in ("jpg", "png"):
        raise ValueError(
            f"generate_dataset: image_format must be 'jpg' or 'png', got {image_format!r}"
        )
    out = Path(out_dir)
    img_dir, ann_dir, set_dir = out / "JPEGImages", out / "Annotations", out / "ImageSets" / "Main"
    for d in (img_dir, ann_dir, set_dir):
        d.mkdir(parents=True, exist_ok=True)
    ds = SyntheticDataset(n_images, seed, classes, image_size, camera, **dataset_kwargs)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if image_format == "jpg" else []
    ids = []
    per_class = {c: 0 for c in ds.classes}
    blocked = empty = 0
    for i in range(n_images):
        f = ds.frame(i)
        image_id = f"{seed:04d}_{i:06d}"
        name = f"{image_id}.{image_format}"
        if not cv2.imwrite(str(img_dir / name), f.image, params):
            raise OSError(f"generate_dataset: could not write {img_dir / name}")
        write_voc_xml(
            ann_dir / f"{image_id}.xml",
            filename=name,
            width=f.image.shape[1],
            height=f.image.shape[0],
            boxes=f.boxes,
            labels=f.labels,
            difficult=list(f.difficult),
            truncated=list(f.truncated),
            distances=list(f.distances),
            path_blocked=f.path_blocked,
        )
        ids.append(image_id)
        for lb in f.labels:
            per_class[lb] += 1
        blocked += f.path_blocked
        empty += len(f) == 0
    (set_dir / f"{image_set}.txt").write_text("".join(i + "\n" for i in ids))
    n = max(1, n_images)
    return {
        "n_images": n_images,
        "objects_per_class": per_class,
        "path_blocked_fraction": blocked / n,
        "empty_fraction": empty / n,
        "mean_objects": sum(per_class.values()) / n,
        "dir": str(out),
    }


def contact_sheet(
    frames: Sequence[RenderedFrame], columns: int = 3, draw_boxes: bool = True
) -> np.ndarray:
    """Tile frames into one BGR image, boxes and labels drawn, for looking at the data."""
    if not frames:
        raise ValueError("contact_sheet: no frames")
    h, w = frames[0].image.shape[:2]
    rows = math.ceil(len(frames) / columns)
    sheet = np.zeros((rows * h, columns * w, 3), np.uint8)
    for k, f in enumerate(frames):
        img = f.image.copy()
        if draw_boxes:
            for b, lb, ip in zip(f.boxes, f.labels, f.in_path):
                colour = (0, 0, 255) if ip else (0, 255, 0)
                p1 = (int(b[0]), int(b[1]))
                p2 = (int(math.ceil(b[2])) - 1, int(math.ceil(b[3])) - 1)
                cv2.rectangle(img, p1, p2, colour, 1)
                cv2.putText(img, lb, (p1[0] + 1, p1[1] + 9), cv2.FONT_HERSHEY_PLAIN, 0.7, colour, 1)
        r, c = divmod(k, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = img
    return sheet
