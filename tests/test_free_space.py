"""The class-agnostic free-space check on hand-made frames (tests/free_space_scenes.py).

The shipped camera (20 cm up, 5 degrees down, 320 x 240), the path corridor +/-0.2 m, 3 m
ahead of the lens; every frame is checked cold (the floor learned from that frame alone)
unless a test says otherwise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.free_space import (
    NON_FLOOR,
    FreeSpaceChecker,
    FreeSpaceParams,
    FreeSpaceResult,
)
from tests.free_space_scenes import Painter, gravel, tiles

BEIGE = (110, 130, 150)  # BGR
GREY = (128, 128, 128)
HALF_WIDTH = 0.2


def check(image: np.ndarray, range_m: float = 3.0, camera: CameraConfig | None = None,
          **params) -> FreeSpaceResult:
    checker = FreeSpaceChecker(camera or CameraConfig(), HALF_WIDTH, range_m, online=False,
                               params=FreeSpaceParams(**params))
    return checker.check(image)


def corridor(floor=BEIGE, camera: CameraModel | None = None) -> Painter:
    p = Painter(camera)
    p.floor(floor)
    p.walls()
    return p


# ---------------------------------------------------------------------------- the must-shows

def test_a_plain_floor_is_clear():
    r = check(corridor().image)
    assert not r.blocked and r.distance_m is None and r.sighting() is None
    assert r.floor_fraction > 0.99


def test_a_box_on_the_floor_blocks_at_its_near_face():
    p = corridor()
    p.box(1.2, 0.0, 0.4, 0.4, 0.3, (60, 140, 60))  # near face 1.0 m ahead of the lens
    r = check(p.image)
    assert r.blocked
    assert r.distance_m == pytest.approx(1.0, abs=0.08)
    right, left = r.lateral_span_m
    assert right == pytest.approx(-0.2, abs=0.05) and left == pytest.approx(0.2, abs=0.05)


@pytest.mark.parametrize("near", [0.6, 1.0, 1.5, 2.0, 2.6])
def test_the_distance_follows_the_box(near):
    p = corridor()
    p.box(near + 0.2, 0.05, 0.4, 0.3, 0.25, (150, 60, 40))
    r = check(p.image)
    assert r.blocked
    # a row of the working image is ~1 cm deep at 0.6 m and ~25 cm at 2.6 m
    assert r.distance_m == pytest.approx(near, rel=0.08)


def test_a_plain_untextured_box_blocks():
    # one flat colour on every face: no edges inside it, no texture, no shading
    p = corridor(floor=(150, 150, 160))
    x0, x1, y0, y1, h = 1.3, 1.7, -0.2, 0.2, 0.35
    colour = (40, 60, 170)
    for face in ([(x0, y0, 0), (x0, y1, 0), (x0, y1, h), (x0, y0, h)],
                 [(x0, y0, h), (x1, y0, h), (x1, y1, h), (x0, y1, h)]):
        p.polygon(face, colour)
    r = check(p.image)
    assert r.blocked and r.distance_m == pytest.approx(1.3, abs=0.1)


def test_through_a_doorway_the_floor_goes_on_to_the_wall_beyond():
    # an end wall 1.5 m ahead with a 0.9 m doorway in it; the floor goes on through the
    # door to the far wall of the next room, 2.6 m ahead. Our call: the door wall is not
    # in the path (the path goes through the opening), the wall beyond is, at its distance
    p = Painter()
    p.floor(BEIGE, x1=2.6)
    p.walls(end=None)
    wall = (180, 180, 200)
    p.wall(1.5, 0.6, 1.5, 0.45, 2.4, wall)
    p.wall(1.5, -0.45, 1.5, -0.6, 2.4, wall)
    p.polygon([(1.5, -0.45, 2.0), (1.5, 0.45, 2.0), (1.5, 0.45, 2.4), (1.5, -0.45, 2.4)], wall)
    p.wall(2.6, -2.0, 2.6, 2.0, 2.4, (100, 160, 200))
    r = check(p.image)
    assert r.blocked and r.distance_m == pytest.approx(2.6, abs=0.25)
    # looking 2 m ahead: through the door the path is clear
    assert not check(p.image, range_m=2.0).blocked


def test_a_shadow_across_the_path_is_not_an_obstacle():
    p = corridor()
    p.darken([(1.0, -0.6, 0), (1.6, -0.6, 0), (1.6, 0.6, 0), (1.0, 0.6, 0)], 0.65, soft_px=2.0)
    assert not check(p.image).blocked


def test_a_shadow_on_a_grey_floor_is_not_an_obstacle():
    p = corridor(floor=GREY)
    p.darken([(0.8, -0.6, 0), (1.4, -0.6, 0), (1.4, 0.6, 0), (0.8, 0.6, 0)], 0.8, soft_px=2.0)
    assert not check(p.image).blocked


def test_a_shadow_under_the_box_does_not_move_it():
    p = corridor()
    p.darken([(0.9, -0.3, 0), (1.6, -0.3, 0), (1.6, 0.3, 0), (0.9, 0.3, 0)], 0.7, soft_px=3.0)
    p.box(1.3, 0.0, 0.4, 0.4, 0.3, (60, 140, 60))  # near face 1.1 m
    r = check(p.image)
    assert r.blocked and r.distance_m == pytest.approx(1.1, abs=0.1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_gravel_floor_is_clear(seed):
    p = Painter()
    p.textured_floor(gravel(seed), 0.01)
    p.walls()
    assert not check(p.image).blocked


def test_a_box_on_gravel_blocks():
    p = Painter()
    p.textured_floor(gravel(3, base=(120, 125, 130), contrast=30.0), 0.01)
    p.walls()
    p.box(1.4, 0.0, 0.4, 0.4, 0.3, (40, 170, 210))  # near face 1.2 m
    r = check(p.image)
    assert r.blocked and r.distance_m == pytest.approx(1.2, abs=0.12)


def test_a_tiled_floor_is_clear():
    p = Painter()
    p.textured_floor(tiles(np.random.default_rng(4)), 0.01)
    p.walls()
    assert not check(p.image).blocked


@pytest.mark.parametrize("at, width", [(0.7, 0.1), (1.3, 0.1), (2.0, 0.05), (2.5, 0.12)])
def test_a_line_painted_across_the_floor_is_not_an_obstacle(at, width):
    p = corridor()
    p.polygon([(at, -0.6, 0), (at + width, -0.6, 0), (at + width, 0.6, 0), (at, 0.6, 0)],
              (40, 200, 230))
    assert not check(p.image).blocked


def test_a_line_painted_along_the_path_is_not_an_obstacle():
    p = corridor()
    p.polygon([(0.0, -0.03, 0), (20.0, -0.03, 0), (20.0, 0.03, 0), (0.0, 0.03, 0)],
              (40, 200, 230))
    assert not check(p.image).blocked


# ---------------------------------------------------------------------------- the corridor

def test_an_obstacle_beside_the_path_does_not_block_it():
    p = corridor(floor=BEIGE)
    p.walls(left=1.2, right=1.2)
    p.box(1.2, 0.55, 0.4, 0.3, 0.4, (60, 140, 60))  # its near side 0.4 m left of centre
    assert not check(p.image).blocked


def test_a_box_half_in_the_path_is_reported_whole():
    p = corridor()
    p.walls(left=1.2, right=1.2)
    p.box(1.2, -0.35, 0.4, 0.4, 0.3, (60, 140, 60))  # from -0.55 to -0.15 m
    r = check(p.image)
    assert r.blocked
    right, left = r.lateral_span_m
    assert left == pytest.approx(-0.15, abs=0.05) and right == pytest.approx(-0.55, abs=0.07)
    s = r.sighting()
    assert s is not None and s.cls == NON_FLOOR and s.lateral_span_m == r.lateral_span_m
    assert s.bearing_rad < 0  # to the right
    forward = s.distance_m * math.cos(s.bearing_rad)
    assert forward == pytest.approx(r.distance_m)


def test_the_range_limits_what_it_reports():
    p = corridor()
    p.box(1.6, 0.0, 0.4, 0.4, 0.3, (60, 140, 60))  # near face 1.4 m
    assert check(p.image).blocked
    assert not check(p.image, range_m=1.2).blocked
    checker = FreeSpaceChecker(CameraConfig(), HALF_WIDTH, 3.0, online=False)
    assert not checker.check(p.image, range_m=1.2).blocked  # a known wall 1.5 m on
    r = checker.check(p.image, range_m=0.3)  # a wall right ahead: nothing to see or learn
    assert not r.blocked and r.range_m == 0.3


def test_distances_are_from_the_lens():
    offset = CameraConfig(forward_offset_m=0.15)
    p = corridor(camera=CameraModel(offset))
    p.box(1.35, 0.0, 0.4, 0.4, 0.3, (60, 140, 60))  # near face 1.15 m from the reference
    r = check(p.image, camera=offset)
    assert r.distance_m == pytest.approx(1.0, abs=0.08)


def test_any_frame_size_works():
    small = CameraModel(CameraConfig(image_width=160, image_height=120))
    p = corridor(camera=small)
    p.box(1.2, 0.0, 0.4, 0.4, 0.3, (60, 140, 60))
    checker = FreeSpaceChecker(CameraConfig(), HALF_WIDTH, 3.0, online=False)
    r = checker.check(p.image)  # the configured 320 x 240 optics at 160 x 120
    assert r.blocked and r.distance_m == pytest.approx(1.0, abs=0.1)


def test_a_camera_that_sees_no_floor_sees_nothing_in_the_way():
    up = CameraConfig(pitch_deg=-40.0)  # the horizon below the image
    r = FreeSpaceChecker(up, HALF_WIDTH, 3.0).check(np.full((240, 320, 3), 90, np.uint8))
    assert not r.blocked


def test_a_frame_that_is_not_bgr_is_refused():
    checker = FreeSpaceChecker(CameraConfig(), HALF_WIDTH, 3.0)
    with pytest.raises(ValueError, match="BGR"):
        checker.check(np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError):
        FreeSpaceChecker(CameraConfig(), 0.0, 3.0)
    with pytest.raises(ValueError):
        FreeSpaceParams(shadow_min=0.0)


# ---------------------------------------------------------------------------- online

def test_online_an_obstacle_in_the_reference_strip_is_not_learned_as_floor():
    # the robot saw the bare floor, then something came right up in front of it
    floor = corridor().image
    p = corridor()
    p.box(0.55, 0.0, 0.5, 0.6, 0.3, (60, 140, 60))  # covers the reference strip (near 0.3 m)
    near = p.image
    assert not check(near).blocked  # cold: the box is all the floor it knows
    checker = FreeSpaceChecker(CameraConfig(), HALF_WIDTH, 3.0, online=True)
    assert not checker.check(floor).blocked
    r = checker.check(near)
    assert r.blocked and r.distance_m < 0.45
    assert r.reference_agreement < 0.5


def test_online_a_new_floor_is_learned_after_a_while():
    checker = FreeSpaceChecker(CameraConfig(), HALF_WIDTH, 3.0, online=True)
    checker.check(corridor(floor=BEIGE).image)
    carpet = corridor(floor=(60, 60, 140)).image
    seen = [checker.check(carpet).blocked for _ in range(checker.params.relearn_after + 1)]
    assert seen[0] and not seen[-1]
    checker.reset()
    assert not checker.check(corridor(floor=(20, 140, 40)).image).blocked
