"""The robot runs the detector's inference side only (issue 13, item 4).

`alpha_n_daemon.detection` is inference: the model and its parts, the camera model, the live
detector, the `[detector]` config, the class vocabulary (`detection.classes`) and torch's
thread count (`detection.threads`). `alpha_n_daemon.detection.training` is the rest: the
synthetic scene generator, the dataset readers, the trainer, evaluation and plots. What
`alpha-n run` imports (the CLI's parsers, the supervisor, the tasks, the devices, the live
detector and the model) must hold none of the training side; each check imports in a fresh
interpreter and reads its `sys.modules`.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DETECTION = REPO / "alpha_n_daemon" / "detection"

TRAINING_PACKAGE = "alpha_n_daemon.detection.training"
#: The scene generator (synth*, plain_scenes), dataset readers, training, evaluation, plots.
TRAINING_NAMES = (
    "synth",
    "synth_annotate",
    "synth_geometry",
    "synth_meshes",
    "synth_render",
    "synth_scenes",
    "synth_styles",
    "synth_textures",
    "synth_world",
    "plain_scenes",
    "datasets",
    "train",
    "evaluate",
    "evaluate_fused",
    "plots",
)
#: Where they are, and where they were before the split (nothing may come back there).
FORBIDDEN = (
    TRAINING_PACKAGE,
    *(f"{TRAINING_PACKAGE}.{name}" for name in TRAINING_NAMES),
    *(f"alpha_n_daemon.detection.{name}" for name in TRAINING_NAMES),
)

MARK = "LOADED_MODULES="


def _modules_after(code: str) -> set[str]:
    """sys.modules of a fresh interpreter (in the repository root) after running `code`."""
    script = f"{code}\nimport json, sys\nprint({MARK!r} + json.dumps(sorted(sys.modules)))\n"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith(MARK)]
    return set(json.loads(line[len(MARK):]))


def _training_side(modules: set[str]) -> list[str]:
    """The forbidden modules among `modules` (any module of the training package counts)."""
    return sorted(m for m in modules
                  if m in FORBIDDEN or m.startswith(TRAINING_PACKAGE + "."))


def test_the_forbidden_list_names_every_module_of_the_training_package():
    on_disk = {p.stem for p in (DETECTION / "training").glob("*.py")} - {"__init__"}
    assert on_disk == set(TRAINING_NAMES)
    # and none of them is left (or back) beside the inference modules
    assert not [n for n in TRAINING_NAMES if (DETECTION / f"{n}.py").exists()]


def test_no_inference_module_imports_the_training_side():
    """Statically, lazy imports inside functions included: the rule, not just today's path."""
    offenders = []
    for path in sorted(DETECTION.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            if _training_side(set(names)):
                offenders.append(f"{path.name}:{node.lineno}: {names[0]}")
    assert offenders == []


@pytest.mark.slow
def test_the_daemons_modules_import_no_generator_training_or_evaluation_module():
    # What `alpha-n run` imports: every command's parser (the CLI builds them all), the run
    # command, the supervisor, every task, the devices, the live detector and the model;
    # then the default simulated devices (ground-truth detector) built as `run` builds them.
    loaded = _modules_after("""
import asyncio, importlib, pkgutil
import alpha_n_daemon.tasks
for info in pkgutil.iter_modules(alpha_n_daemon.tasks.__path__):
    importlib.import_module("alpha_n_daemon.tasks." + info.name)
import alpha_n_daemon.runtime.supervisor
import alpha_n_daemon.runtime.devices
import alpha_n_daemon.detection.live_detector
import alpha_n_daemon.detection.model
import alpha_n_daemon.commands.run
from alpha_n_daemon.cli import build_parser
build_parser()
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.devices import build_devices
from tests.sim.harness import config
cfg = config()
assert cfg.runtime.backend == "sim" and cfg.camera.sim_detector == "ground_truth"
loop = asyncio.new_event_loop()
build_devices(cfg, FloorMap.from_config(cfg.map), loop)
loop.close()
""")
    # the check looked at what it should have
    assert {"alpha_n_daemon.runtime.supervisor", "alpha_n_daemon.tasks.camera",
            "alpha_n_daemon.detection.live_detector", "alpha_n_daemon.detection.model",
            "alpha_n_daemon.commands.detector", "alpha_n_daemon.drivers.sim.devices",
            "torch"} <= loaded
    assert _training_side(loaded) == []


@pytest.mark.slow
def test_building_the_robot_backends_devices_imports_no_training_module():
    # The robot backend as `alpha-n run` builds it: the real OpenCV camera driver (not
    # opened) and the real LiveDetector with the shipped weights (torch, the model loaded);
    # the motor and RFID drivers are stand-ins (no hardware here).
    loaded = _modules_after("""
from alpha_n_daemon.runtime.devices import RobotFactories, build_robot_devices
from tests.sim.harness import config

class Stub:
    def close(self):
        pass

cfg = config({"runtime": {"backend": "robot"},
              "motors": {"driver": "serial", "serial": {"port": "/dev/ttyACM0"}},
              "rfid": {"driver": "mfrc522"}, "imu": {"driver": "none"},
              "camera": {"source": "/dev/video0"}})
assert cfg.detector.weights == "builtin"
devices = build_robot_devices(cfg, RobotFactories(motors=lambda c: Stub(),
                                                  rfid=lambda c: Stub()))
assert type(devices.detector).__name__ == "LiveDetector"
assert type(devices.camera).__name__ == "OpenCvCamera"
for worker in devices.workers():
    worker.shutdown()
""")
    assert {"alpha_n_daemon.detection.model", "alpha_n_daemon.drivers.opencv_camera",
            "torch"} <= loaded
    assert "alpha_n_daemon.drivers.sim.rendered_camera" not in loaded
    assert _training_side(loaded) == []


def test_the_simulators_rendered_camera_loads_the_renderer_and_nothing_else_of_training():
    # `[camera] sim_detector = "model"` renders frames: the renderer and its scene
    # description come along, but not the scene generator, datasets, trainer or evaluation.
    loaded = _modules_after("import alpha_n_daemon.drivers.sim.rendered_camera")
    renderer = {f"{TRAINING_PACKAGE}.{n}" for n in (
        "synth_annotate", "synth_geometry", "synth_meshes", "synth_render", "synth_textures",
        "synth_world")}
    assert set(_training_side(loaded)) == {TRAINING_PACKAGE, *renderer}


def test_the_class_vocabulary_is_on_the_inference_side():
    loaded = _modules_after("""
from alpha_n_daemon.detection.classes import (
    CORNER_CLASS, DOOR_CLASS, KNOWN_CLASSES, OBSTACLE_CLASSES, STRUCTURE_CLASSES)
from alpha_n_daemon.detection.config import DEFAULT_CLASSES
assert DEFAULT_CLASSES == OBSTACLE_CLASSES
assert STRUCTURE_CLASSES == (DOOR_CLASS, CORNER_CLASS) == ("door", "wall_corner")
assert KNOWN_CLASSES == (*OBSTACLE_CLASSES, *STRUCTURE_CLASSES)
""")
    assert _training_side(loaded) == []

    # the generator takes its names from there (the same objects, not copies)
    from alpha_n_daemon.detection import classes, live_detector
    from alpha_n_daemon.detection.training import synth, synth_world

    assert synth_world.OBSTACLE_CLASSES is classes.OBSTACLE_CLASSES
    assert synth_world.RENDERABLE_CLASSES is classes.KNOWN_CLASSES
    assert synth.DOOR_CLASS is classes.DOOR_CLASS and synth.CORNER_CLASS is classes.CORNER_CLASS
    assert live_detector.STRUCTURE_CLASSES is classes.STRUCTURE_CLASSES


def test_one_function_sets_torchs_thread_count():
    calls = []
    for root in ("alpha_n_daemon", "scripts"):
        for path in sorted((REPO / root).rglob("*.py")):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if "set_num_threads(" in line or "set_num_interop_threads(" in line:
                    calls.append(f"{path.relative_to(REPO)}:{n}")
    assert [c.rsplit(":", 1)[0] for c in calls] == ["alpha_n_daemon/detection/threads.py"] * 2
