"""The free-space check in simulated missions with the rendered camera: a plain
(`paint`ed) obstacle, the stage the devices attach, reports that say what each source
said, and a mission passing a plain untextured box (the shipped model)."""

from __future__ import annotations

import asyncio
import tomllib

import numpy as np
import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import ConfigError, load_config
from alpha_n_daemon.drivers.sim.rendered_camera import RenderedSimCamera
from alpha_n_daemon.drivers.sim.world import SimWorld
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.devices import build_free_space
from tests.sim.harness import RELIABLE_SIM, REPO, config, make_daemon
from tests.sim.test_rendered_camera import TINY_MODEL

GREY = [150, 150, 150]
#: on corridor D-E (D at (0, -6), E at (5, -6), 1.2 m wide) a box 0.4 m across, its centre
#: 0.35 m south of the centre line: 0.75 m to pass it on the north side
PLAIN_BOX = {"row": 6.35, "col": 2.5, "radius_m": 0.2, "cls": "box", "paint": GREY}


def test_a_painted_obstacle_is_drawn_bare_in_its_colour():
    cfg = config(RELIABLE_SIM, {"simulation": {"obstacles": [
        {"row": 6.0, "col": 1.5, "radius_m": 0.2, "cls": "box", "paint": [40, 60, 200]}]}})
    fm = FloorMap.from_config(cfg.map)
    world = SimWorld.at_node(cfg, fm, lambda: 0.0, "D", 0.0, 1440, 300)
    camera = RenderedSimCamera(world, cfg.camera.geometry())
    image = camera.read()
    frame = camera.last_frame
    x1, y1, x2, y2 = frame.boxes[frame.labels.index("box")].astype(int)
    face = image[y1 + 3:y2 - 3, x1 + 3:x2 - 3].reshape(-1, 3).astype(float)
    # one flat-shaded colour per face (no tape or label on it), of the paint's hue
    assert len(np.unique(face, axis=0)) <= 4
    hues = face / face.sum(axis=1, keepdims=True)
    assert np.allclose(hues, np.array([40, 60, 200]) / 300, atol=0.04)
    assert camera.paints == [(40, 60, 200)]


def test_paint_is_three_bgr_values():
    for bad in ([0, 0, 256], [0, 0], "red"):
        with pytest.raises(ConfigError, match="paint"):
            config({"simulation": {"obstacles": [{"row": 6, "col": 1, "paint": bad}]}})


def test_the_stage_comes_with_real_frames_only():
    fm = FloorMap.from_config(config().map)
    assert build_free_space(config(), fm) is None  # the ground-truth simulator: no frames
    stage = build_free_space(config({"camera": {"sim_detector": "model"}}), fm)
    assert stage is not None and stage.fusion == "either" and stage.walls is not None
    assert stage.lens_offset_m == 0.15 and stage.checker.range_m == 3.0
    assert build_free_space(config({"camera": {"sim_detector": "model",
                                               "free_space": "off"}}), fm) is None
    robot = config({"runtime": {"backend": "robot"}, "camera": {"free_space": "both"}})
    assert build_free_space(robot, fm).fusion == "both"


async def test_rendered_missions_report_what_each_source_said():
    loop = asyncio.get_running_loop()
    cfg = config(RELIABLE_SIM, {"camera": {"sim_detector": "model"}, "detector": TINY_MODEL,
                                "simulation": {"obstacles": [PLAIN_BOX]}})
    daemon = make_daemon(cfg)
    reports = []
    original = daemon.bus.obstacles.publish
    daemon.bus.obstacles.publish = lambda r: (reports.append(r), original(r))
    loop.call_at(loop.time() + 2.0, daemon.request_stop, "test over")
    assert await daemon.run() == exit_codes.OK
    assert daemon.devices.free_space is not None
    assert reports and all(r.fusion == "either" for r in reports)
    assert all({v.source for v in r.sources} == {"detector", "free_space"} for r in reports)


@pytest.mark.slow
@pytest.mark.parametrize("fusion", ["either", "only"])
async def test_a_mission_passes_a_plain_untextured_box_without_contact(fusion):
    # the shipped model on rendered frames, and the free-space check beside it
    raw = tomllib.loads((REPO / "scenarios" / "plain_box_rendered.toml").read_text())
    assert raw["simulation"]["obstacles"] == [PLAIN_BOX]
    cfg = load_config(REPO / "scenarios" / "plain_box_rendered.toml")
    cfg = cfg.model_copy(update={"camera": cfg.camera.model_copy(
        update={"free_space": fusion})})
    daemon = make_daemon(cfg)
    seen = []
    original = daemon.bus.obstacles.publish
    daemon.bus.obstacles.publish = lambda r: (seen.append(r), original(r))
    assert await daemon.run() == exit_codes.OK
    (mission,) = daemon.executor.results
    assert mission.status == "completed" and mission.visited == ["D", "E"]
    assert mission.collisions == 0 and mission.min_clearance_m > 0.05
    # the check saw the box on the way
    assert any(v.source == "free_space" and v.distance_m is not None
               for r in seen for v in r.sources)
