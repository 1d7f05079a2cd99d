"""The robot's own path-blocked verdict in `alpha-n detector evaluate`: the detector's
decision fused with the free-space check (detection/training/evaluate_fused.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from alpha_n_daemon.commands import detector as detector_cmd
from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.training.evaluate import PathGeometry, make_record
from alpha_n_daemon.detection.training.evaluate_fused import (
    FreeSpaceVerdicts,
    fused_summaries,
    scene_walls,
)
from alpha_n_daemon.detection.training.plain_scenes import PlainSceneDataset
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.perception.path_assessment import Verdict

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CAMERA = CameraModel(CameraConfig())
PATH = PathGeometry(0.20, 3.0)


def record(blocked: bool | None, detected_in_path: bool):
    """A record whose one detection stands 1.5 m ahead on the centre line (or none)."""
    boxes, scores = np.zeros((0, 4)), np.zeros(0)
    if detected_in_path:
        u, v = CAMERA.project_point(1.5, 0.0, 0.0)  # its foot on the floor
        boxes, scores = np.array([[u - 20, v - 60, u + 20, v]]), np.array([0.9])
    return make_record([], [], boxes, scores, [1] * len(scores),
                       image_size=(CAMERA.height, CAMERA.width), path_blocked=blocked)


def test_the_summaries_count_each_source_and_the_fusion() -> None:
    records = [record(True, True), record(True, False), record(False, False),
               record(False, True), record(None, True)]  # the last has no path flag
    free = [Verdict(False), Verdict(True, 1.0), Verdict(True, 2.0), Verdict(False),
            Verdict(True, 1.0)]
    det, fs, fused = fused_summaries(records, free, CAMERA, PATH, 0.5, "either")
    assert (det.n, det.correct, det.missed_blocked, det.false_alarms) == (4, 2, 1, 1)
    assert (fs.n, fs.correct, fs.missed_blocked, fs.false_alarms) == (4, 2, 1, 1)
    # either: blocked when one says so: both blocked scenes caught, both clear ones alarmed
    assert (fused.source, fused.correct, fused.missed_blocked, fused.false_alarms) == \
        ("either", 2, 0, 2)
    assert fused.blocked_scenes == 2 and fused.missed_fraction == 0.0
    both = fused_summaries(records, free, CAMERA, PATH, 0.5, "both")[2]
    assert (both.missed_blocked, both.false_alarms) == (2, 0)
    with pytest.raises(ValueError, match="4 free-space verdicts"):
        fused_summaries(records, free[:4], CAMERA, PATH, 0.5, "either")


def test_the_check_looks_short_of_the_scene_walls_and_keeps_the_samples() -> None:
    data = SyntheticDataset(12, 7, camera=CAMERA, path_half_width_m=PATH.half_width_m,
                            path_length_m=PATH.length_m)
    wrapped = FreeSpaceVerdicts(data, CAMERA, PATH, 0.3)
    samples = list(wrapped)
    assert [s.image_id for s in samples] == [data[i].image_id for i in range(12)]
    assert len(wrapped.verdicts) == len(wrapped.ranges_m) == 12
    reach = PATH.length_m - CAMERA.config.forward_offset_m
    for i, looked in enumerate(wrapped.ranges_m):
        walls, pose = scene_walls(data, i)
        wall = walls.distance_ahead(pose.x, pose.y, pose.theta,
                                    CAMERA.config.forward_offset_m, PATH.half_width_m)
        assert looked == pytest.approx(max(0.0, min(reach, wall - 0.3)))
    assert any(r < reach for r in wrapped.ranges_m)  # some scene has a wall in the path
    for v in wrapped.verdicts:  # whatever stops the floor stands within the range looked at
        assert v.distance_m is None or v.distance_m <= reach + 1e-9
    # the independent drawer says nothing of walls: its end wall stands past the path
    plain = PlainSceneDataset(2, 3, camera=CAMERA, path_half_width_m=0.2, path_length_m=3.0)
    assert scene_walls(plain, 0) is None
    wrapped = FreeSpaceVerdicts(plain, CAMERA, PATH, 0.3)
    assert len(list(wrapped)) == 2 and wrapped.ranges_m == [pytest.approx(reach)] * 2


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = detector_cmd.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_evaluate_reports_the_robots_verdict_beside_the_detectors(
        capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_cli(capsys, "evaluate", "--synthetic", "3", "--seed", "1000",
                             "--styles", "plain", "--style-images", "3", "--json",
                             "--threads", "1")
    assert code == 0, err
    d = json.loads(out)
    robot = d["robot_verdict"]
    assert robot["fusion"] == "either"  # the default [camera] free_space
    # (the in-domain set: the looks the shipped model was trained on)
    assert list(robot["sets"]) == ["in-domain (textured+flat+low_light+degraded)", "plain"]
    for name, sources in robot["sets"].items():
        assert list(sources) == ["detector", "free space", "either"]
        det = sources["detector"]
        ref = d["path_blocked"] if name.startswith("in-domain") else \
            d["style_families"]["plain"]["path_blocked"]
        # the detector's line is the evaluation's own decision
        assert det["n"] == ref["n_cases"] and det["missed_blocked"] == ref["pos_cases_missed"]
        assert math.isclose(det["accuracy"], ref["accuracy"])
        # either never misses what the detector caught
        assert sources["either"]["missed_blocked"] <= det["missed_blocked"]
    code, out, err = run_cli(capsys, "evaluate", "--synthetic", "2", "--seed", "1000",
                             "--free-space", "off", "--threads", "1")
    assert code == 0 and "as the robot decides" not in out
    code, out, err = run_cli(capsys, "evaluate", "--synthetic", "2", "--seed", "1000",
                             "--free-space", "both", "--threads", "1")
    assert code == 0 and "[camera] free_space = both" in out
    with pytest.raises(SystemExit) as stop:
        run_cli(capsys, "evaluate", "--synthetic", "2", "--free-space", "never")
    assert stop.value.code == 2 and "--free-space" in capsys.readouterr().err
