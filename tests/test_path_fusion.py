"""Fusing the detector with the free-space check: the rule's truth table, the sightings the
daemon acts on, the obstacle report's per-source verdicts, the map's walls ahead, and the
camera task running both on a frame."""

from __future__ import annotations

import asyncio
import itertools
import math
from typing import get_args

import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.free_space import NON_FLOOR, FreeSpaceChecker
from alpha_n_daemon.messages import PathState, Pose, Sighting
from alpha_n_daemon.perception.camera_section import FREE_SPACE_MODES, FreeSpaceMode
from alpha_n_daemon.perception.known_walls import KnownWalls
from alpha_n_daemon.perception.path_assessment import (
    DETECTOR,
    FREE_SPACE,
    FUSION_MODES,
    Verdict,
    assess_path,
    forward_and_lateral,
    fuse_sightings,
    fuse_verdicts,
    in_corridor,
)
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from alpha_n_daemon.runtime.workers import InlineWorker
from alpha_n_daemon.tasks.camera import CameraTask, FreeSpaceStage
from tests.free_space_scenes import Painter
from tests.sim.harness import config

HALF = 0.2
RANGE = 3.0


def at(forward: float, lateral: float = 0.0, cls: str = "box", width: float = 0.3) -> Sighting:
    half = width / 2
    return Sighting(cls, 0.9, math.atan2(lateral, forward), math.hypot(forward, lateral), width,
                    lateral_span_m=(lateral - half, lateral + half))


# ---------------------------------------------------------------------------- the rule

B, C = Verdict(True, 1.0), Verdict(False, None)

#: (mode, detector blocked, free space blocked) -> fused blocked
TRUTH_TABLE = {
    ("off", False, False): False, ("off", True, False): True,
    ("off", False, True): False, ("off", True, True): True,
    ("either", False, False): False, ("either", True, False): True,
    ("either", False, True): True, ("either", True, True): True,
    ("both", False, False): False, ("both", True, False): False,
    ("both", False, True): False, ("both", True, True): True,
    ("only", False, False): False, ("only", True, False): False,
    ("only", False, True): True, ("only", True, True): True,
}


@pytest.mark.parametrize("mode, det, free", list(TRUTH_TABLE))
def test_the_fusion_truth_table(mode, det, free):
    fused = fuse_verdicts(mode, B if det else C, B if free else C)
    assert fused.blocked is TRUTH_TABLE[(mode, det, free)]
    if not fused.blocked:
        assert fused.distance_m is None


def test_the_fused_distance_is_the_nearer_sources():
    near, far = Verdict(True, 0.8), Verdict(True, 2.0)
    assert fuse_verdicts("either", near, far).distance_m == 0.8
    assert fuse_verdicts("either", far, near).distance_m == 0.8
    assert fuse_verdicts("either", C, far).distance_m == 2.0
    assert fuse_verdicts("both", far, near).distance_m == 2.0  # the detector's obstacle
    assert fuse_verdicts("only", near, far).distance_m == 0.8  # a confirmed detection
    assert fuse_verdicts("only", C, far).distance_m == 2.0


def test_the_config_offers_the_modes_the_rule_knows():
    assert FREE_SPACE_MODES == get_args(FreeSpaceMode) == FUSION_MODES
    assert config().camera.free_space == "either"  # the default (docs/free-space.md)
    with pytest.raises(Exception, match="free_space"):
        config({"camera": {"free_space": "maybe"}})
    with pytest.raises(ValueError, match="unknown free-space fusion"):
        fuse_verdicts("maybe", B, B)


# ---------------------------------------------------------------------------- sightings

DETECTOR_CASES = {
    "none": [],
    "in path": [at(1.0)],
    "beside": [at(1.0, 0.6)],
    "far in path": [at(3.5)],
    "in path and beside": [at(1.5), at(0.8, -0.7)],
}
FREE_CASES = {"clear": None, "stop": at(1.2, 0.0, NON_FLOOR, 0.4)}


def _verdict(sightings, reach=RANGE) -> Verdict:
    ahead = [forward_and_lateral(s)[0] for s in sightings
             if in_corridor(s, HALF) and forward_and_lateral(s)[0] <= reach]
    return Verdict(bool(ahead), min(ahead) if ahead else None)


@pytest.mark.parametrize("mode, det, free", list(itertools.product(
    FUSION_MODES, DETECTOR_CASES, FREE_CASES)))
def test_the_sightings_follow_the_rule(mode, det, free):
    # "blocked" here: something in the corridor within the free-space check's range
    dets, fs = DETECTOR_CASES[det], FREE_CASES[free]
    fused = fuse_sightings(mode, dets, fs, RANGE, HALF)
    assert _verdict(fused) == fuse_verdicts(mode, _verdict(dets),
                                            _verdict([fs] if fs else []))
    # what is beside the path, or beyond what the check looked at, is never dropped
    # (the local planner steers round it); the check's own sighting only where it counts
    kept = [s for s in dets if not in_corridor(s, HALF) or forward_and_lateral(s)[0] > RANGE]
    if mode != "off":
        assert all(s in fused for s in kept)
    assert (fs is not None and fs in fused) is (fs is not None and mode in ("either", "only"))


def test_the_report_says_what_each_source_said():
    detector = [at(2.0, cls="bag")]
    free = at(0.6, 0.05, NON_FLOOR, 0.4)
    r = assess_path(detector, HALF, 0.8, 1.0, 0.05, 1.1, free_space=free,
                    free_space_range_m=RANGE, fusion="either")
    assert r.state is PathState.BLOCKED and r.nearest is free and r.fusion == "either"
    by = {v.source: v for v in r.sources}
    assert by[DETECTOR].state is PathState.CLEAR and by[DETECTOR].cls == "bag"
    assert by[DETECTOR].distance_m == pytest.approx(2.0)
    assert by[FREE_SPACE].state is PathState.BLOCKED and by[FREE_SPACE].cls == NON_FLOOR
    assert by[FREE_SPACE].distance_m == pytest.approx(0.6)
    # "both": the free space confirms the bag, and only the bag is acted on
    r = assess_path(detector, HALF, 2.5, 1.0, 0.05, 1.1, free_space=free,
                    free_space_range_m=RANGE, fusion="both")
    assert r.state is PathState.BLOCKED and r.nearest.cls == "bag"
    # "both" with the floor clear: a detection of bare floor is dropped
    r = assess_path(detector, HALF, 2.5, 1.0, 0.05, 1.1, free_space=None,
                    free_space_range_m=RANGE, fusion="both")
    assert r.state is PathState.CLEAR and r.sightings == ()
    assert {v.source: v.state for v in r.sources} == {DETECTOR: PathState.BLOCKED,
                                                       FREE_SPACE: PathState.CLEAR}


def test_without_the_check_the_report_is_the_detectors():
    detector = [at(0.5)]
    for kwargs in ({}, {"free_space_range_m": RANGE, "fusion": "off"}):
        r = assess_path(detector, HALF, 0.8, 1.0, 0.05, 1.1, **kwargs)
        assert r.state is PathState.BLOCKED and r.sources == () and r.fusion == "off"


# ---------------------------------------------------------------------------- known walls

def test_the_maps_walls_ahead():
    # one corridor 4 m long east from (0, 0), 1.2 m wide: walls 0.6 m past each end node
    walls = KnownWalls(np.array([[[-0.6, 0.6], [4.6, 0.6]], [[-0.6, -0.6], [4.6, -0.6]],
                                 [[4.6, -0.6], [4.6, 0.6]], [[-0.6, -0.6], [-0.6, 0.6]]]))
    assert walls.distance_ahead(0.0, 0.0, 0.0, 0.15, 0.2) == pytest.approx(4.45)
    assert walls.distance_ahead(4.0, 0.0, 0.0, 0.15, 0.2) == pytest.approx(0.45)
    assert walls.distance_ahead(1.0, 0.0, math.pi, 0.0, 0.2) == pytest.approx(1.6)
    # facing the side wall: 0.6 m; a little turned, the strip meets it further on
    assert walls.distance_ahead(1.0, 0.0, math.pi / 2, 0.0, 0.2) == pytest.approx(0.6)
    assert walls.distance_ahead(1.0, 0.0, 0.3, 0.0, 0.2) == pytest.approx(
        (0.6 - 0.2 * math.cos(0.3)) / math.sin(0.3), rel=1e-6)
    assert KnownWalls(np.zeros((0, 2, 2))).distance_ahead(0, 0, 0, 0, 0.2) == math.inf


def test_the_shipped_maps_walls():
    from alpha_n_daemon.planning import FloorMap

    fm = FloorMap.from_config(config().map)
    walls = KnownWalls.from_floor_map(fm)
    x, y = fm.position_m("A")  # the corner room: corridors east and south
    assert walls.distance_ahead(x, y, math.pi, 0.15, 0.2) == pytest.approx(0.45)
    assert walls.distance_ahead(x, y, 0.0, 0.15, 0.2) == pytest.approx(13.45)


class _Checker:
    def __init__(self, range_m: float):
        self.range_m = range_m
        self.asked: list[float | None] = []

    def check(self, image, range_m=None):
        self.asked.append(range_m)
        return FreeSpaceChecker(CameraConfig(), HALF, self.range_m, online=False).check(
            image, range_m)


def test_the_stage_looks_up_to_a_margin_short_of_a_known_wall():
    walls = KnownWalls(np.array([[[2.0, -1.0], [2.0, 1.0]]]))
    stage = FreeSpaceStage(_Checker(3.0), "either", walls, lens_offset_m=0.15,
                           wall_margin_m=0.3)
    assert stage.range_for(None, HALF) == 3.0  # no pose yet: all of it
    assert stage.range_for(Pose(0.0, 0.0, 0.0, 0.0), HALF) == pytest.approx(1.85 - 0.3)
    assert stage.range_for(Pose(0.0, 0.0, math.pi, 0.0), HALF) == 3.0
    assert stage.range_for(Pose(1.8, 0.0, 0.0, 0.0), HALF) == 0.0  # 5 cm from it


# ---------------------------------------------------------------------------- the camera task

class _Frames:
    def __init__(self, image):
        self.image = image

    def read(self):
        return self.image

    def close(self):
        pass


class _Blind:
    """A detector that sees nothing (a plain box it was never trained on)."""

    def detect(self, image):
        return []


def _run(task: CameraTask, bus: Bus, frames: int = 3):
    async def go():
        runner = asyncio.create_task(task.run())
        reports = []
        version = 0
        for _ in range(frames):
            report, version = await bus.obstacles.next_after(version)
            reports.append(report)
        runner.cancel()
        await asyncio.gather(runner, return_exceptions=True)
        return reports

    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(go())


def _box_frame() -> np.ndarray:
    p = Painter(CameraModel(CameraConfig()))
    p.floor((110, 130, 150))
    p.walls()
    p.box(0.8, 0.0, 0.4, 0.4, 0.3, (200, 200, 60))  # near face 0.6 m ahead
    return p.image


@pytest.mark.parametrize("mode, blocked", [("off", False), ("either", True), ("both", False),
                                           ("only", True)])
def test_the_camera_task_runs_the_check_beside_a_detector_that_sees_nothing(mode, blocked):
    bus = Bus()
    checker = FreeSpaceChecker(CameraConfig(), HALF, RANGE)
    task = CameraTask(_Frames(_box_frame()), InlineWorker("camera"), _Blind(),
                      InlineWorker("detector"), bus, 0.1, corridor_half_width_m=HALF,
                      stop_distance_m=0.8, free_space=FreeSpaceStage(checker, mode))
    reports = _run(task, bus)
    last = reports[-1]
    assert (last.state is PathState.BLOCKED) is blocked
    if mode == "off":
        assert last.sources == () and checker.frames == 0
        return
    by = {v.source: v for v in last.sources}
    assert by[DETECTOR].state is PathState.CLEAR
    assert by[FREE_SPACE].state is PathState.BLOCKED
    assert by[FREE_SPACE].distance_m == pytest.approx(0.6, abs=0.06)
    assert task.stats.free_space_blocked == len(reports)
    assert task.stats.disagreements == len(reports)
    assert checker.frames == len(reports)


def test_the_camera_task_leaves_a_known_wall_out():
    bus = Bus()
    bus.pose.publish(Pose(0.0, 0.0, 0.0, 0.0))
    checker = _Checker(RANGE)
    walls = KnownWalls(np.array([[[0.7, -1.0], [0.7, 1.0]]]))  # a wall 0.1 m behind the box
    task = CameraTask(_Frames(_box_frame()), InlineWorker("camera"), _Blind(),
                      InlineWorker("detector"), bus, 0.1, corridor_half_width_m=HALF,
                      stop_distance_m=0.8,
                      free_space=FreeSpaceStage(checker, "either", walls, 0.0, 0.3))
    reports = _run(task, bus)
    assert reports[-1].state is PathState.CLEAR  # looked 0.4 m ahead only
    assert checker.asked[-1] == pytest.approx(0.4)
