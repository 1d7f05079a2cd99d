"""The independent plain-scene drawer: labels right by construction (dead ahead -> blocked
with its box in the image centre, beside -> clear, nothing -> clear), boxes that hug the
drawn pixels, and a path rule that means what the project's does."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraModel
from alpha_n_daemon.detection.training.evaluate import PathGeometry, path_blocked_decision
from alpha_n_daemon.detection.training.plain_scenes import (
    PlainFrame,
    PlainObstacle,
    PlainScene,
    PlainSceneDataset,
    draw_plain_scene,
)
from alpha_n_daemon.detection.training.synth import Obstacle, in_path

PATH = PathGeometry(0.20, 3.0)  # the CLI's: robot radius 0.15 m + 0.05 m, 3 m ahead


def corridor(*obstacles: PlainObstacle) -> PlainScene:
    return PlainScene(
        left_m=1.6, right_m=1.6, length_m=12.0, wall_height_m=2.5,
        floor_colour=(90, 110, 120), wall_colour=(200, 205, 210),
        ceiling_colour=(235, 235, 235), end_colour=(120, 120, 130),
        light_dir=(0.3, 0.2, 0.9), ambient=0.6, obstacles=obstacles,
    )


def draw(scene: PlainScene) -> PlainFrame:
    return draw_plain_scene(scene, CameraModel.default(), path_half_width_m=PATH.half_width_m,
                            path_length_m=PATH.length_m)


def box_at(forward: float, lateral: float, yaw: float = 0.0) -> PlainObstacle:
    return PlainObstacle("box", forward, lateral, 0.4, 0.4, 0.4, yaw, (40, 90, 200))


def test_box_dead_ahead_is_blocked_and_centred() -> None:
    cam = CameraModel.default()
    f = draw(corridor(box_at(1.0, 0.0)))
    assert f.labels == ["box"] and f.path_blocked and f.in_path.tolist() == [True]
    x1, y1, x2, y2 = f.boxes[0]
    assert abs(0.5 * (x1 + x2) - cam.cx) < 1.0  # symmetric about the centre column
    assert 0.25 * cam.width < x1 < x2 < 0.75 * cam.width  # in the central half
    assert y2 > cam.horizon_v and y2 < cam.height  # stands on the floor, wholly in view
    assert not f.truncated[0] and not f.difficult[0]
    assert f.distances[0] == pytest.approx(0.8, abs=1e-6)  # near face 0.2 m before 1 m
    # the box is the extent of the projected corners (a 0.4 m cube at 0.8-1.2 m)
    corners = np.array([[x, y, z] for x in (0.8, 1.2) for y in (-0.2, 0.2) for z in (0, 0.4)])
    uv, _ = cam.project_robot(corners)
    np.testing.assert_allclose(f.boxes[0], [*uv.min(0), *uv.max(0)], atol=1e-3)


@pytest.mark.parametrize("forward", [1.0, 2.5])
def test_obstacle_beside_the_path_is_clear(forward: float) -> None:
    f = draw(corridor(box_at(forward, 1.2)))
    assert not f.path_blocked
    if forward == 2.5:  # in view there (at 1 m, 1.2 m aside is outside the field of view)
        assert f.labels == ["box"] and f.in_path.tolist() == [False]
        assert 0.5 * (f.boxes[0][0] + f.boxes[0][2]) < CameraModel.default().cx  # on the left
    else:
        assert f.labels == []


def test_nothing_is_clear() -> None:
    f = draw(corridor())
    assert len(f) == 0 and not f.path_blocked and f.boxes.shape == (0, 4)
    assert f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8


def test_cylinder_and_legs_ahead() -> None:
    cyl = PlainObstacle("cylinder", 1.2, 0.05, 0.35, 0.35, 0.6, colour=(30, 30, 160))
    legs = PlainObstacle("legs", 1.0, -0.1, 0.12, 0.22, 0.85, yaw=0.3, colour=(60, 40, 30))
    for ob, label in ((cyl, "bin"), (legs, "person_legs")):
        f = draw(corridor(ob))
        assert f.labels == [label] and f.path_blocked
    # legs 0.85 m tall at 1 m reach above the top of the image: cut by the border there
    f = draw(corridor(legs))
    assert f.truncated[0] and f.boxes[0][1] == 0.0


def test_boxes_hug_the_drawn_pixels() -> None:
    cam = CameraModel.default()
    ds = PlainSceneDataset(30, seed=3, path_half_width_m=PATH.half_width_m)
    checked = 0
    for i in range(len(ds)):
        scene = ds.scene(i)
        f = ds.frame(i)
        assert len(f) == len(scene.obstacles)  # one obstacle or none, always in view
        if not len(f):
            continue
        empty = draw_plain_scene(replace(scene, obstacles=()), cam)
        ys, xs = np.nonzero(np.any(f.image != empty.image, axis=2))
        pixels = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
        # The box is the exact geometric extent; OpenCV's anti-aliased fill shades pixels
        # up to about 2 px beyond an edge (its plain fill up to 1.4 px, on these scenes).
        np.testing.assert_allclose(f.boxes[0], pixels, atol=2.2)
        checked += 1
    assert checked >= 15


def test_path_rule_is_the_projects() -> None:
    # The same box, as the main generator's Obstacle: the same in_path verdict.
    rng = np.random.default_rng(0)
    for _ in range(100):
        fwd, lat, yaw = rng.uniform(0.5, 3.5), rng.uniform(-0.8, 0.8), rng.uniform(0, math.pi)
        size = (float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.2, 0.6)), 0.4)
        plain = PlainObstacle("box", fwd, lat, *size, yaw=yaw)
        ob = Obstacle("box", fwd, lat, yaw, size)
        f = draw(corridor(plain))
        if len(f):
            assert f.in_path[0] == in_path(ob, (0.0, 0.0, 0.0), PATH.half_width_m, PATH.length_m)


def test_random_scenes_and_the_box_based_decision_agree() -> None:
    # Fed the drawer's own boxes, the evaluation's path test gives the drawer's labels
    # (300 scenes of seed 5: all 300 images agree).
    ds = PlainSceneDataset(60, seed=5, path_half_width_m=PATH.half_width_m)
    blocked = empty = agree = 0
    for i in range(len(ds)):
        f = ds.frame(i)
        d = path_blocked_decision(f.boxes, np.ones(len(f)), ds.camera, PATH, 0.5)
        agree += d.blocked == f.path_blocked
        blocked += f.path_blocked
        empty += len(f) == 0
        for ob in ds.scene(i).obstacles:
            if f.path_blocked:
                assert 0.7 <= ob.forward_m <= 1.4 and abs(ob.lateral_m) <= 0.1
            else:
                assert 0.5 <= abs(ob.lateral_m) <= 1.3
    assert agree == len(ds)
    assert 0.25 * len(ds) <= blocked <= 0.55 * len(ds)
    assert 0.08 * len(ds) <= empty <= 0.35 * len(ds)
    s = ds[0]
    assert s.meta["style"] == "plain" and s.image_id == "plain-5-000000"
    again = PlainSceneDataset(60, seed=5, path_half_width_m=PATH.half_width_m)[0]
    np.testing.assert_array_equal(s.image, again.image)


def test_only_the_requested_classes_are_drawn() -> None:
    ds = PlainSceneDataset(20, seed=1, classes=("box", "cone"))
    assert ds.kinds == ("box",)
    assert {lb for i in range(len(ds)) for lb in ds.frame(i).labels} <= {"box"}
    with pytest.raises(ValueError, match="none of the classes"):
        PlainSceneDataset(2, classes=("cone", "table"))
