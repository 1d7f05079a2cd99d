"""The rendered simulated camera: corridor walls from the map, obstacles where the world
has them, the live detector's view of them agreeing with the ground-truth detector, and
the real Faster R-CNN running in a simulated daemon (virtual time)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import ConfigError
from alpha_n_daemon.detection.live_detector import LiveDetector
from alpha_n_daemon.drivers.sim.devices import GroundTruthDetector
from alpha_n_daemon.drivers.sim.rendered_camera import (
    RenderedSimCamera,
    corridor_walls,
    outline_segments,
)
from alpha_n_daemon.drivers.sim.world import SimWorld
from alpha_n_daemon.messages import PathState
from alpha_n_daemon.planning import FloorMap
from tests.sim.harness import RELIABLE_SIM, config, make_daemon


def _segments(walls):
    return {frozenset({(round(w.x1, 6), round(w.y1, 6)), (round(w.x2, 6), round(w.y2, 6))})
            for w in walls}


def test_the_walls_outline_the_corridors_with_openings_where_they_meet():
    # an L: A(0,0) - B(0,2) east, then B - C(2,2) south; 1 m cells, corridors 1 m wide
    cfg = config({"map": {"cell_size_m": 1.0, "corridor_width_m": 1.0,
                          "nodes": [{"id": "A", "row": 0, "col": 0},
                                    {"id": "B", "row": 0, "col": 2},
                                    {"id": "C", "row": 2, "col": 2}],
                          "edges": [{"from": "A", "to": "B"}, {"from": "B", "to": "C"}]},
                  "missions": []})
    walls = corridor_walls(FloorMap.from_config(cfg.map))
    corners = [(-0.5, -0.5), (1.5, -0.5), (1.5, -2.5), (2.5, -2.5), (2.5, 0.5), (-0.5, 0.5)]
    expected = {frozenset({corners[i], corners[(i + 1) % 6]}) for i in range(6)}
    assert _segments(walls) == expected


def test_a_t_junction_and_a_narrower_branch_leave_the_junction_open():
    # a corridor 2 m wide along y = 0 from x = -2 to 2, a 1 m branch south from (0, 0)
    rects = [(-3.0, -1.0, 3.0, 1.0), (-0.5, -4.5, 0.5, 0.5)]
    segs = {frozenset({(a, b), (c, d)}) for a, b, c, d in outline_segments(rects)}
    assert segs == {
        frozenset({(-3.0, 1.0), (3.0, 1.0)}),  # the far wall runs straight across
        frozenset({(-3.0, -1.0), (-3.0, 1.0)}), frozenset({(3.0, -1.0), (3.0, 1.0)}),
        frozenset({(-3.0, -1.0), (-0.5, -1.0)}), frozenset({(0.5, -1.0), (3.0, -1.0)}),
        frozenset({(-0.5, -4.5), (-0.5, -1.0)}), frozenset({(0.5, -4.5), (0.5, -1.0)}),
        frozenset({(-0.5, -4.5), (0.5, -4.5)}),
    }


def _world(obstacles, node="D", heading=0.0, **camera):
    cfg = config(RELIABLE_SIM, {"simulation": {"obstacles": obstacles}, "camera": camera})
    fm = FloorMap.from_config(cfg.map)
    world = SimWorld.at_node(cfg, fm, lambda: 0.0, node, heading, 1440, 300)
    return cfg, world


def test_the_rendered_obstacle_appears_where_the_ground_truth_detector_sees_it():
    # D is at (0, -6) facing east down corridor D-E; a box 2.2 m ahead, 0.3 m to the left
    cfg, world = _world([{"row": 5.7, "col": 2.2, "radius_m": 0.2, "cls": "box"},
                         {"row": 6.0, "col": 1.0, "radius_m": 0.2, "appear_at_s": 50}],
                        forward_offset_m=0.15)
    camera = RenderedSimCamera(world, cfg.camera.geometry())
    image = camera.read()
    frame = camera.last_frame
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    rows = [i for i, lb in enumerate(frame.labels) if lb == "box"]
    assert len(rows) == 1  # the second one has not appeared yet
    box = frame.boxes[rows[0]]
    # the box covers the obstacle's pixels in the instance mask
    ident = frame.instance_ids[rows[0]]
    ys, xs = np.nonzero(frame.instance_mask == ident)
    assert xs.min() >= box[0] - 1 and xs.max() <= box[2] + 1 and ys.max() <= box[3] + 1

    truth = GroundTruthDetector(world)  # the camera's view and position from cfg.camera
    (seen,) = truth.detect(image)
    ob = world.obstacles[0]
    expected_bearing = math.atan2(ob.y - world.y, ob.x - (world.x + 0.15))
    assert seen.bearing_rad == pytest.approx(expected_bearing, abs=1e-9)
    u, v = 0.5 * (box[0] + box[2]), box[3]
    centre = camera.camera.ground_point_from_pixel(u, v)
    assert centre is not None
    # bottom-centre of the box: the obstacle's bearing seen from the reference point
    assert centre[1] == pytest.approx(math.atan2(ob.y - world.y, ob.x - world.x), abs=0.02)

    live = LiveDetector(_TruthModel(camera, "box"), ("box",), cfg.camera.geometry())
    (s,) = live.detect(image)
    assert s.bearing_rad == pytest.approx(seen.bearing_rad, abs=0.02)
    # to the middle of the near face of the square drawn around the disc, from the lens
    near_face = (ob.x - ob.radius_m - (world.x + 0.15), ob.y - world.y)
    assert s.distance_m == pytest.approx(math.hypot(*near_face), abs=0.02)
    assert seen.distance_m == pytest.approx(s.distance_m, rel=0.08)  # disc vs square, noise
    assert s.width_m == pytest.approx(2 * ob.radius_m, abs=0.03)


def test_a_walking_obstacle_is_drawn_where_it_is_now():
    clock = [0.0]
    cfg = config(RELIABLE_SIM, {"simulation": {"obstacles": [
        {"row": 6, "col": 3.5, "to_row": 6, "to_col": 1.5, "speed_mps": 0.5,
         "cls": "person_legs"}]}})
    world = SimWorld.at_node(cfg, FloorMap.from_config(cfg.map), lambda: clock[0], "D", 0.0,
                             1440, 300)
    camera = RenderedSimCamera(world, cfg.camera.geometry())
    live = LiveDetector(_TruthModel(camera, "person_legs"), ("person_legs",),
                        cfg.camera.geometry())
    seen = []
    for t in (0.0, 2.0):
        clock[0] = t
        (s,) = live.detect(camera.read())
        seen.append(s.distance_m)
    # it walked 1 m towards the robot; near face = centre - r, measured from the lens
    lens = cfg.camera.forward_offset_m
    assert seen[0] == pytest.approx(3.5 - 0.2 - lens, abs=0.03)
    assert seen[1] == pytest.approx(2.5 - 0.2 - lens, abs=0.03)


class _TruthModel:
    """A perfect detector: the renderer's own boxes of `cls` in the camera's last frame."""

    def __init__(self, camera: RenderedSimCamera, cls: str):
        self.camera, self.cls = camera, cls

    def detect(self, _image):
        f = self.camera.last_frame
        rows = [i for i, lb in enumerate(f.labels) if lb == self.cls]
        return type("D", (), {"boxes": f.boxes[rows], "scores": np.ones(len(rows)),
                              "labels": np.ones(len(rows), np.int64)})


def test_an_obstacle_class_the_renderer_cannot_draw_is_named():
    cfg, world = _world([{"row": 6, "col": 2, "cls": "sofa"}])
    with pytest.raises(ValueError, match=r"simulation.obstacles\[0\]: class 'sofa'"):
        RenderedSimCamera(world, cfg.camera.geometry())


def test_sim_detector_is_checked():
    with pytest.raises(ConfigError, match="camera.sim_detector"):
        config({"camera": {"sim_detector": "neural"}})


TINY_MODEL = {"weights": None, "width_multiplier": 0.0625, "input_size": 64, "fc_width": 16,
              "rpn_pre_nms_top_n_test": 200, "rpn_post_nms_top_n_test": 20,
              "torch_threads": 1}


async def test_with_the_model_detector_the_daemon_runs_the_network_on_rendered_frames():
    loop = asyncio.get_running_loop()
    cfg = config(RELIABLE_SIM, {"camera": {"sim_detector": "model"}, "detector": TINY_MODEL,
                                "simulation": {"detector_latency_s": 0.07,
                                               "obstacles": [{"row": 2.5, "col": 0.0}]}})
    daemon = make_daemon(cfg)
    reports = []
    original = daemon.bus.obstacles.publish
    daemon.bus.obstacles.publish = lambda r: (reports.append(r), original(r))
    loop.call_at(loop.time() + 3.0, daemon.request_stop, "test over")
    assert await daemon.run() == exit_codes.OK

    devices = daemon.devices
    assert isinstance(devices.camera, RenderedSimCamera)
    assert isinstance(devices.detector, LiveDetector)
    # a frame every camera period (0.1 s), each reported 0.07 s after it was taken
    assert 28 <= len(reports) <= 30
    assert np.diff([r.frame_captured_at for r in reports]) == pytest.approx(0.1)
    # every rendered frame went through the network; the last may still be "computing"
    assert devices.detector.frames == devices.camera.frames
    assert len(reports) in (devices.camera.frames, devices.camera.frames - 1)
    assert all(r.state in (PathState.CLEAR, PathState.BLOCKED) for r in reports)
    assert all(r.latency_s == pytest.approx(0.07) for r in reports)
    assert all(r.age(r.t) == pytest.approx(0.07) for r in reports)
    # the frames were real renders of the corridor with the box in it
    assert "box" in devices.camera.last_frame.labels
