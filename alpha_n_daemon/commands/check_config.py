"""`alpha-n check-config FILE`: validate a config, print a one-line summary.

What `run` would refuse, this refuses too: besides the config's own validation (which
`load_config` does for every command, missions' routes included), the checks that start-up
makes before anything moves: the robot backend's driver choices (the very checks of
runtime.devices.build_robot_devices) and the detector's weights file (it must exist, be a
regular file and load as a detector checkpoint that fits `[detector]`). Where the config
runs the detector model (`detector_model_use`), the weights are also loaded as the daemon
loads them (`detector_load_problems`, which `run` makes too before anything moves).
"""

from __future__ import annotations

import argparse
import collections
import os
import pickle
import stat
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from alpha_n_daemon.commands import load_config_or_exit, report_config_error
from alpha_n_daemon.config import AlphaNConfig, ConfigError, ConfigProblem


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("check-config", help="validate a config file")
    parser.add_argument("file", metavar="FILE")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config_or_exit(args.file)
    problems = startup_problems(cfg)
    if problems:
        report_config_error(ConfigError(args.file, problems))
    corridors = len({frozenset((e.from_, e.to)) for e in cfg.map.edges})
    missions = ", ".join(f"{m.source}->{m.destination}" for m in cfg.missions) or "none"
    socket_path = cfg.runtime.control_socket_path
    print(
        f"{args.file}: OK: {len(cfg.map.nodes)} nodes, {corridors} corridors "
        f"(cell {cfg.map.cell_size_m:g} m); missions: {missions}; "
        f"backend {cfg.runtime.backend}"
        + ("" if socket_path is None else f"; control API on {socket_path}")
    )
    return 0


def startup_problems(cfg: AlphaNConfig) -> list[ConfigProblem]:
    """What start-up would refuse in a config that validates: every problem, none moved."""
    problems = [*_robot_backend_problems(cfg), *detector_weights_problems(cfg)]
    if not any(p.where == "detector.weights" for p in problems):
        problems += detector_load_problems(cfg)
    return problems


def detector_model_use(cfg: AlphaNConfig) -> str | None:
    """The setting that makes start-up build the detector model, None where it does not (as
    runtime.devices decides): the robot backend always runs it, the simulation only with
    `[camera] sim_detector = "model"` (its "ground_truth" detector reads the world)."""
    if cfg.runtime.backend == "robot":
        return 'runtime.backend = "robot"'
    if cfg.camera.sim_detector == "model":
        return 'camera.sim_detector = "model"'
    return None


def detector_load_problems(cfg: AlphaNConfig) -> list[ConfigProblem]:
    """Where the config runs the detector model (`detector_model_use`) and names weights:
    load them as the daemon will (live_detector.load_configured_model), so what the header
    check cannot see (weights whose shapes are not the network's, ...) is refused before
    anything moves. Imports torch and builds the model: a fraction of a second for the
    shipped one, on top of torch's import."""
    if cfg.detector.weights is None or detector_model_use(cfg) is None:
        return []
    from alpha_n_daemon.detection.live_detector import load_configured_model

    try:
        load_configured_model(cfg.detector)
    except ValueError as exc:  # model.CheckpointError: importing it here would import torch
        #                        before load_configured_model sets up its threads
        return [ConfigProblem("detector.weights", str(exc))]
    return []


class _DriversReached(Exception):
    """Raised by the first driver factory: every check before a driver is built passed."""


def _stop_before_building(cfg: AlphaNConfig) -> Any:
    raise _DriversReached


def _robot_backend_problems(cfg: AlphaNConfig) -> Iterator[ConfigProblem]:
    """build_robot_devices's own checks, run up to (not including) building a driver."""
    if cfg.runtime.backend != "robot":
        return
    from alpha_n_daemon.runtime.devices import DeviceSetupError, RobotFactories, build_robot_devices

    stop = _stop_before_building
    try:
        build_robot_devices(cfg, RobotFactories(motors=stop, rfid=stop, camera=stop,
                                                detector=stop))
    except _DriversReached:
        return
    except DeviceSetupError as exc:
        text = str(exc).removeprefix('runtime.backend = "robot": ')
        for part in text.split("; "):
            key, _, what = part.partition(" ")
            if "." in key and what:  # "motors.driver must name ...": name that key
                yield ConfigProblem(key, f'{what} (runtime.backend = "robot")')
            else:
                yield ConfigProblem("runtime.backend", part)


def detector_weights_problems(cfg: AlphaNConfig) -> list[ConfigProblem]:
    """The configured `[detector] weights` file: there, a regular file, and a detector
    checkpoint (model.save_checkpoint's format) whose architecture fits `[detector]`.

    Cheap, and without importing torch: the archive's checksums are verified (a damaged file
    loads without complaint otherwise), then only the checkpoint's small pickle (format,
    config, the state dict's names and shapes) is read, by an unpickler that resolves no
    code: torch's own objects in it become placeholders, anything else is refused (as
    `torch.load(weights_only=True)` refuses it). No model is built."""
    if cfg.detector.weights is None:
        return []
    path = _weights_path(cfg.detector.weights)

    def problem(what: str) -> list[ConfigProblem]:
        return [ConfigProblem("detector.weights", f"{path}: {what}")]

    try:
        info = os.stat(path)
    except OSError as exc:
        return problem(exc.strerror or str(exc))
    except ValueError as exc:  # a NUL byte in the path
        return problem(str(exc))
    if not stat.S_ISREG(info.st_mode):
        return problem("not a regular file")
    if info.st_size == 0:
        return problem("empty file, not a detector checkpoint")
    payload = read_checkpoint_header(path)
    if isinstance(payload, str):
        return problem(payload)
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        return problem(f"not a detector checkpoint (want format {CHECKPOINT_FORMAT!r})")
    from pydantic import ValidationError

    from alpha_n_daemon.detection.config import ARCHITECTURE_FIELDS, DetectorConfig

    try:
        saved = DetectorConfig.model_validate(payload.get("config"))
    except ValidationError:
        return problem("a detector checkpoint whose own [detector] config is not valid")
    state = payload.get("state_dict")
    if not isinstance(state, dict) or not state or not all(
            isinstance(v, _Tensor) for v in state.values()):
        return problem("a detector checkpoint without its weights (state_dict)")
    mismatched = [f for f in ARCHITECTURE_FIELDS if getattr(cfg.detector, f) != getattr(saved, f)]
    if mismatched:
        detail = ", ".join(
            f"{f}: config {getattr(cfg.detector, f)!r} vs checkpoint {getattr(saved, f)!r}"
            for f in mismatched)
        return problem(f"does not fit the config ({detail})")
    return []


#: detection.model's CHECKPOINT_FORMAT and BUILTIN_WEIGHTS (that module imports torch: a
#: test there checks these agree)
CHECKPOINT_FORMAT = "alpha-n/faster-rcnn-vgg16/1"
BUILTIN_WEIGHTS = "builtin"


def _weights_path(weights: str) -> Path:
    """detection.model.resolve_weights, without importing torch."""
    if weights == BUILTIN_WEIGHTS:
        import alpha_n_daemon

        return Path(alpha_n_daemon.__file__).resolve().parent / "models" / "detector.pt"
    return Path(weights)


class _Tensor:
    """A tensor of the checkpoint, by its shape only (its data is not read)."""

    def __init__(self, shape: object):
        self.shape = shape


class _TorchGlobal:
    """A torch class or function the pickle names: never imported, a placeholder."""

    def __init__(self, module: str, name: str):
        self.module, self.name = module, name

    def __call__(self, *args: object, **kwargs: object) -> object:
        if self.name.startswith("_rebuild_") and len(args) > 2:
            return _Tensor(args[2])  # _rebuild_tensor_v2(storage, offset, size, ...)
        return self


class _HeaderUnpickler(pickle.Unpickler):
    def __init__(self, file: Any, records: set[str]):
        super().__init__(file)
        self.records = records

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if module == "torch" or module.startswith("torch."):
            return _TorchGlobal(module, name)
        raise pickle.UnpicklingError(f"it names {module}.{name}, which no checkpoint holds")

    def persistent_load(self, pid: Any) -> object:
        # a tensor's storage: ("storage", storage type, record key, location, numel)
        if not (isinstance(pid, tuple) and len(pid) >= 3 and pid[0] == "storage"):
            raise pickle.UnpicklingError("an unknown kind of persistent record")
        if str(pid[2]) not in self.records:
            raise pickle.UnpicklingError(f"tensor data record {pid[2]} is missing")
        return pid


def read_checkpoint_header(path: Path) -> object:
    """The payload of a torch.save checkpoint, its tensors as _Tensor placeholders; a
    string saying why the file is not one."""
    try:
        if not zipfile.is_zipfile(path):  # torch.save writes a zip archive
            return ("not a torch.save checkpoint (no zip archive in it: truncated, corrupt or "
                    "another kind of file)")
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()  # every member's CRC: a few ms per MB
            if damaged is not None:
                return f"corrupt: {damaged} in it fails its CRC check"
            names = archive.namelist()
            pickles = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
            if len(pickles) != 1:
                return "not a torch.save checkpoint (no data.pkl in the archive)"
            prefix = pickles[0].removesuffix("data.pkl")
            records = {n.removeprefix(f"{prefix}data/") for n in names
                       if n.startswith(f"{prefix}data/")}
            with archive.open(pickles[0]) as stream:
                return _HeaderUnpickler(stream, records).load()
    except (OSError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            RecursionError, MemoryError, pickle.UnpicklingError, zipfile.BadZipFile,
            zipfile.LargeZipFile) as exc:
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        if len(first_line) > 120:
            first_line = first_line[:117] + "..."
        return f"cannot be read as a detector checkpoint ({first_line})"
