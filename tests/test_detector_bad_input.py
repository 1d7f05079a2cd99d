"""Bad input to the obstacle detector's commands and its loading path.

Every case ends in a clear one-line error naming the culprit (the file, the option, the
value), exit 2 and no traceback: weights that are not a checkpoint (`detector detect /
evaluate / train`, and `check-config` / `run` where the config runs the model), images of
extreme shape, a non-image among good images, and a `--score-threshold` outside [0, 1].
Driven in this process through the commands' own entry points (as test_detector_cli.py
does), with a tiny model so each test takes a fraction of a second.
"""

from __future__ import annotations

import json
import signal
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch

from alpha_n_daemon import cli, exit_codes
from alpha_n_daemon.commands import detector as detector_cmd
from alpha_n_daemon.commands import run as run_cmd
from alpha_n_daemon.detection import live_detector
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.live_detector import LiveDetector
from alpha_n_daemon.detection.model import (
    CHECKPOINT_FORMAT,
    MAX_ASPECT_RATIO,
    MIN_IMAGE_SIDE,
    CheckpointError,
    FasterRCNN,
    image_size_problem,
    load_checkpoint,
    preprocess,
    resize_scale,
    save_checkpoint,
)
from alpha_n_daemon.perception.camera_section import CameraSection
from tests.tiny_detector import TINY_CONFIG

REPO = Path(__file__).resolve().parents[1]

#: the architecture of tests/tiny_detector.py's TINY_CONFIG (so its checkpoints fit it)
TINY = DetectorConfig(
    classes=("box", "cone"), width_multiplier=0.125, input_size=72, roi_output_size=3,
    fc_width=32, rpn_pre_nms_top_n_test=200, rpn_post_nms_top_n_test=20, weights=None,
    score_threshold=0.3, torch_threads=1,
)
#: the same network as a `[detector]` section over the shipped daemon config
TINY_DETECTOR_TOML = """[detector]
classes = ["box", "cone"]
width_multiplier = 0.125
input_size = 72
roi_output_size = 3
fc_width = 32
torch_threads = 1
"""


# ---------------------------------------------------------------------------- helpers
def detector(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """`alpha-n detector ARGV`: (exit code, stdout, stderr); argparse's exits included."""
    try:
        code = detector_cmd.main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def alpha_n(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """`alpha-n ARGV` (the console script's main) in this process."""
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, *named: str) -> str:
    """stderr is exactly one `error: ...` line naming each of `named`; returns it."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    (line,) = lines
    assert line.startswith("error: "), line
    for text in named:
        assert text in line, (text, line)
    return line


def write_image(path: Path, height: int, width: int, seed: int = 0) -> Path:
    img = np.random.default_rng(seed).integers(0, 255, (height, width, 3), np.uint8)
    assert cv2.imwrite(str(path), img)
    return path


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "tiny.pt"
    save_checkpoint(path, FasterRCNN(TINY).eval(), TINY)
    return path


@pytest.fixture
def image(tmp_path: Path) -> Path:
    return write_image(tmp_path / "good.png", 60, 80)


@pytest.fixture
def quiet_torch_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    """The detector's thread set-up as if done (torch is imported here already, which it
    would warn about): the loading path's own output is what these tests read."""
    monkeypatch.setattr(live_detector._TorchThreads, "applied", 1)


@pytest.fixture
def restore_signals() -> Iterator[None]:
    """`alpha-n run` leaves SIGINT/SIGTERM ignored when it returns: give them back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


# ------------------------------------------------------------------ bad weights files
def _data_offset(data: bytes, info: zipfile.ZipInfo) -> int:
    """Where a stored member's bytes start (its local header's extra may differ from the
    central directory's)."""
    at = info.header_offset
    return at + 30 + int.from_bytes(data[at + 26:at + 28], "little") + int.from_bytes(
        data[at + 28:at + 30], "little")


def make_bad_weights(kind: str, folder: Path, good: Path) -> Path:
    """A weights file of `kind` (see BAD_WEIGHTS) made from the good checkpoint `good`."""
    data = good.read_bytes()
    path = folder / f"{kind}.pt"
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "random":
        path.write_bytes(np.random.default_rng(3).bytes(4096))
    elif kind == "directory":
        path.mkdir()
    elif kind == "damaged":  # a flipped byte inside the largest tensor: only the CRC shows it
        with zipfile.ZipFile(good) as archive:
            info = max(archive.infolist(), key=lambda i: i.file_size)
        damaged = bytearray(data)
        damaged[_data_offset(data, info) + info.file_size // 2] ^= 0xFF
        path.write_bytes(bytes(damaged))
    elif kind == "foreign_zip":
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("notes.txt", "not a checkpoint")
    elif kind == "other_format":
        torch.save({"format": "something/else", "state_dict": {}}, path)
    elif kind == "no_state_dict":
        torch.save({"format": CHECKPOINT_FORMAT, "config": TINY.model_dump(mode="json")}, path)
    elif kind == "bad_config":
        torch.save({"format": CHECKPOINT_FORMAT, "config": {"fc_width": -1},
                    "state_dict": FasterRCNN(TINY).state_dict()}, path)
    elif kind == "missing_tensor":
        state = dict(FasterRCNN(TINY).state_dict())
        del state["roi_head.fc6.weight"]
        torch.save({"format": CHECKPOINT_FORMAT, "config": TINY.model_dump(mode="json"),
                    "state_dict": state}, path)
    elif kind != "missing":
        raise AssertionError(kind)
    return path


#: kind of bad weights file -> what the error says about it (after "FILE: ")
BAD_WEIGHTS = {
    "missing": "detector checkpoint not found",
    "truncated": "not a torch.save checkpoint (no zip archive in it",
    "empty": "empty file",
    "random": "not a torch.save checkpoint (no zip archive in it",
    "directory": "is a directory",
    "damaged": "fails its CRC check",
    "foreign_zip": "not a detector checkpoint (truncated or corrupt: ",
    "other_format": "want format",
    "no_state_dict": "without its weights (state_dict)",
    "bad_config": "own [detector] config is missing or not valid (fc_width: ",
    "missing_tensor": "do not fit its own [detector] config (1 missing, e.g. roi_head.fc6.weight",
}


@pytest.mark.parametrize("kind", BAD_WEIGHTS)
def test_load_checkpoint_raises_one_error_type_naming_the_file(
        kind: str, tiny_weights: Path, tmp_path: Path) -> None:
    path = make_bad_weights(kind, tmp_path, tiny_weights)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and BAD_WEIGHTS[kind] in message
    assert "\n" not in message and len(message) < 300
    assert isinstance(info.value, ValueError)
    if kind == "missing":  # still a FileNotFoundError, as it always was
        assert isinstance(info.value, FileNotFoundError)


@pytest.mark.parametrize("kind", BAD_WEIGHTS)
@pytest.mark.parametrize("command", ["detect", "evaluate", "train"])
def test_bad_weights_are_one_line_errors_of_every_detector_command(
        capsys: pytest.CaptureFixture[str], kind: str, command: str, tiny_weights: Path,
        image: Path, tmp_path: Path) -> None:
    weights = make_bad_weights(kind, tmp_path, tiny_weights)
    argv = {
        "detect": ["detect", str(image), "--weights", str(weights)],
        "evaluate": ["evaluate", "--weights", str(weights), "--synthetic", "2"],
        "train": ["train", "--init-weights", str(weights), "--synthetic", "2", "--val", "1",
                  "--out", str(tmp_path / "run"), "--quiet"],
    }[command]
    code, out, err = detector(capsys, *argv, "--threads", "1")
    assert code == exit_codes.USAGE
    option = "--init-weights" if command == "train" else "--weights"
    one_line_error(err, f"{option}: {weights}: ", BAD_WEIGHTS[kind])
    assert out == ""
    assert not (tmp_path / "run").exists()  # train stopped before anything was written


@pytest.mark.parametrize("kind", ["truncated", "directory", "missing_tensor"])
def test_bad_configured_weights_name_the_config_key(
        capsys: pytest.CaptureFixture[str], kind: str, tiny_weights: Path, image: Path,
        tmp_path: Path) -> None:
    weights = make_bad_weights(kind, tmp_path, tiny_weights)
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_CONFIG + f"weights = {json.dumps(str(weights))}\n")
    code, _, err = detector(capsys, "detect", str(image), "--config", str(config),
                            "--threads", "1")
    assert code == exit_codes.USAGE
    one_line_error(err, f"[detector] weights: {weights}: ", BAD_WEIGHTS[kind])


def test_weights_that_do_not_fit_the_config_name_both(
        capsys: pytest.CaptureFixture[str], tiny_weights: Path, image: Path,
        tmp_path: Path) -> None:
    config = tmp_path / "wide.toml"
    config.write_text(TINY_CONFIG.replace("fc_width = 32", "fc_width = 64"))
    code, _, err = detector(capsys, "detect", str(image), "--config", str(config),
                            "--weights", str(tiny_weights), "--threads", "1")
    assert code == exit_codes.USAGE
    one_line_error(err, f"--weights: {tiny_weights}: does not fit the [detector] config",
                   "fc_width: config 64 vs checkpoint 32")


# ------------------------------------------------------ check-config and run: the weights
def daemon_config(tmp_path: Path, weights: Path, *, model: bool = True,
                  robot: bool = False) -> Path:
    """The shipped config with the tiny network's `[detector]` and these weights; `model`:
    the simulation runs the detector model; `robot`: the robot backend (which always does)."""
    base = tmp_path / "base.toml"
    base.write_text((REPO / "config.toml").read_text())
    extra = ""
    if model:
        extra += '[camera]\nsim_detector = "model"\n'
    if robot:
        extra += ('[runtime]\nbackend = "robot"\n[motors]\ndriver = "serial"\n'
                  '[motors.serial]\nport = "/dev/ttyACM0"\n[rfid]\ndriver = "mfrc522"\n'
                  '[imu]\ndriver = "none"\n')
    path = tmp_path / "daemon.toml"
    path.write_text('extends = "base.toml"\n' + extra + TINY_DETECTOR_TOML
                    + f"weights = {json.dumps(str(weights))}\n")
    return path


@pytest.mark.parametrize("kind", ["truncated", "empty", "random", "directory", "damaged",
                                  "missing_tensor"])
@pytest.mark.parametrize("robot", [False, True], ids=["sim-model", "robot"])
def test_check_config_refuses_weights_the_model_cannot_load(
        capsys: pytest.CaptureFixture[str], quiet_torch_threads: None, kind: str,
        robot: bool, tiny_weights: Path, tmp_path: Path) -> None:
    config = daemon_config(tmp_path, make_bad_weights(kind, tmp_path, tiny_weights),
                           robot=robot)
    code, out, err = alpha_n(capsys, "check-config", str(config))
    assert code == exit_codes.USAGE and out == ""
    assert "Traceback" not in err
    # check-config's report of a bad config: a header, then one line per problem
    header, *problems = err.strip().splitlines()
    assert header == f"error: {config} is not a valid config (1 problem):"
    assert len(problems) == 1
    assert problems[0].startswith(f"  detector.weights: {tmp_path / kind}.pt: ")
    if kind == "missing_tensor":  # the file's header is fine: only loading it shows this
        assert BAD_WEIGHTS[kind] in problems[0]


def test_check_config_loads_the_weights_only_where_the_model_runs(
        capsys: pytest.CaptureFixture[str], quiet_torch_threads: None, tiny_weights: Path,
        tmp_path: Path) -> None:
    code, out, err = alpha_n(capsys, "check-config", str(daemon_config(tmp_path, tiny_weights)))
    assert code == 0 and ": OK: " in out, err
    # the ground-truth simulation never builds the model: its weights are not loaded (their
    # header is still checked, as before)
    weights = make_bad_weights("missing_tensor", tmp_path, tiny_weights)
    code, out, err = alpha_n(capsys, "check-config",
                             str(daemon_config(tmp_path, weights, model=False)))
    assert code == 0 and ": OK: " in out, err


class _NoDaemon:
    """Stands in for runtime.supervisor.Daemon: fails the test if `run` gets as far."""

    def __init__(self, *args: Any, **kwargs: Any):
        raise AssertionError("the daemon was built: the weights were not checked first")


@pytest.mark.parametrize("kind", ["truncated", "empty", "random", "directory", "damaged",
                                  "missing_tensor"])
@pytest.mark.parametrize("robot", [False, True], ids=["sim-model", "robot"])
def test_run_refuses_bad_weights_before_anything_starts(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        quiet_torch_threads: None, restore_signals: None, kind: str, robot: bool,
        tiny_weights: Path, tmp_path: Path) -> None:
    monkeypatch.setattr(run_cmd, "Daemon", _NoDaemon)
    weights = make_bad_weights(kind, tmp_path, tiny_weights)
    config = daemon_config(tmp_path, weights, robot=robot)
    code, out, err = alpha_n(capsys, "run", "--config", str(config), "--log-format", "json")
    assert code == exit_codes.USAGE
    one_line_error(err, f"{config}: detector.weights: {weights}: ", BAD_WEIGHTS[kind])
    assert "daemon_started" not in out


def test_run_does_not_load_weights_the_config_does_not_use(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        restore_signals: None, tiny_weights: Path, tmp_path: Path) -> None:
    built = []

    class StubDaemon:
        def __init__(self, *args: Any, **kwargs: Any):
            built.append(args)

        async def run(self) -> int:
            return 0

    monkeypatch.setattr(run_cmd, "Daemon", StubDaemon)
    monkeypatch.setattr(run_cmd, "configure_logging", lambda *a, **k: None)
    weights = make_bad_weights("missing_tensor", tmp_path, tiny_weights)
    code, _, err = alpha_n(capsys, "run", "--config",
                           str(daemon_config(tmp_path, weights, model=False)))
    assert code == 0 and len(built) == 1, err


# ------------------------------------------------------------- images of extreme shape
@pytest.mark.parametrize(("height", "width"), [(1, 4000), (4000, 1), (3, 50_000)])
def test_the_size_rule_bounds_the_network_input(height: int, width: int) -> None:
    scale = resize_scale(height, width, 224)
    assert round(scale * max(height, width)) <= 224 * MAX_ASPECT_RATIO
    x, _ = preprocess(np.zeros((height, width, 3), np.uint8), 224)
    assert max(x.shape[2:]) <= 224 * MAX_ASPECT_RATIO and min(x.shape[2:]) >= 1
    # frames of ordinary shape are scaled exactly as before
    assert resize_scale(240, 320, 224) == pytest.approx(224 / 240)
    assert resize_scale(100, 1000, 600, 1000) == pytest.approx(1.0)


def test_image_size_limits() -> None:
    assert image_size_problem(240, 320) is None
    assert image_size_problem(MIN_IMAGE_SIDE, int(MIN_IMAGE_SIDE * MAX_ASPECT_RATIO)) is None
    assert image_size_problem(100, 850) == ("850x100 px: aspect ratio 8.5:1 is beyond the "
                                            "detector's 8:1")
    assert image_size_problem(10, 12) == "12x10 px: its shorter side is under 16 px"
    assert image_size_problem(1, 4000) == ("4000x1 px: aspect ratio 4000:1 is beyond the "
                                           "detector's 8:1 and its shorter side is under 16 px")


@pytest.mark.parametrize(("height", "width"), [(1, 4000), (4000, 1)])
def test_detect_refuses_an_image_of_extreme_aspect_ratio_at_once(
        capsys: pytest.CaptureFixture[str], height: int, width: int, tiny_weights: Path,
        tmp_path: Path) -> None:
    strip = write_image(tmp_path / "strip.png", height, width)
    t0 = time.monotonic()
    code, out, err = detector(capsys, "detect", str(strip), "--weights", str(tiny_weights),
                              "--threads", "1")
    assert time.monotonic() - t0 < 5.0  # (it used to grow to 5 GB and never end)
    assert code == exit_codes.USAGE and out == ""
    assert "Traceback" not in err
    first, summary = err.strip().splitlines()
    assert first == (f"error: {strip}: image refused ({width}x{height} px: aspect ratio "
                     "4000:1 is beyond the detector's 8:1 and its shorter side is under 16 px)")
    assert summary == "error: 1 of 1 images could not be run"


def test_detect_takes_an_image_at_the_aspect_limit(
        capsys: pytest.CaptureFixture[str], tiny_weights: Path, tmp_path: Path) -> None:
    wide = write_image(tmp_path / "wide.png", 16, 128)  # 8:1, 16 px: just inside
    code, out, err = detector(capsys, "detect", str(wide), "--weights", str(tiny_weights),
                              "--threads", "1", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert [r["image"] for r in d["images"]] == [str(wide)] and d["errors"] == []


@pytest.mark.parametrize(("height", "width"), [(1, 4000), (4000, 1), (2, 2)])
def test_the_live_detector_runs_a_frame_of_any_shape_in_bounded_time(
        quiet_torch_threads: None, height: int, width: int) -> None:
    det = LiveDetector.from_config(TINY, CameraSection())
    frame = np.random.default_rng(0).integers(0, 255, (height, width, 3), np.uint8)
    t0 = time.monotonic()
    sightings = det.detect(frame)
    assert time.monotonic() - t0 < 5.0
    assert isinstance(sightings, list)


# ------------------------------------------------------- bad images among good ones
def _bad_images(tmp_path: Path) -> dict[str, str]:
    """Inputs that are not images -> what detect says about each."""
    (tmp_path / "notes.png").write_text("not an image\n")
    (tmp_path / "folder").mkdir()
    write_image(tmp_path / "tiny.png", 10, 12)
    return {
        str(tmp_path / "notes.png"): "cannot read image (not an image file OpenCV can decode)",
        str(tmp_path / "missing.png"): "cannot read image (no such file)",
        str(tmp_path / "folder"): "cannot read image (it is a directory)",
        str(tmp_path / "tiny.png"): "image refused (12x10 px: its shorter side is under 16 px)",
    }


def test_detect_reports_the_good_images_and_names_each_bad_one(
        capsys: pytest.CaptureFixture[str], tiny_weights: Path, tmp_path: Path) -> None:
    good = [str(write_image(tmp_path / f"good{i}.png", 60, 80, seed=i)) for i in range(2)]
    bad = _bad_images(tmp_path)
    names = list(bad)
    argv = [good[0], names[0], names[1], good[1], names[2], names[3]]
    code, out, err = detector(capsys, "detect", *argv, "--weights", str(tiny_weights),
                              "--threads", "1")
    assert code == exit_codes.USAGE
    assert "Traceback" not in err
    for name in good:  # reported as usual, in order
        assert f"{name}: " in out and " detections, path " in out
    assert out.index(good[0]) < out.index(good[1])
    assert err.strip().splitlines() == [
        *(f"error: {name}: {why}" for name, why in bad.items()),
        f"error: {len(bad)} of {len(argv)} images could not be run",
    ]


def test_detect_json_lists_the_errors(capsys: pytest.CaptureFixture[str], tiny_weights: Path,
                                      tmp_path: Path) -> None:
    good = str(write_image(tmp_path / "good.png", 60, 80))
    bad = _bad_images(tmp_path)
    code, out, err = detector(capsys, "detect", *bad, good, "--weights", str(tiny_weights),
                              "--json", "--out", str(tmp_path / "annotated"), "--threads", "1")
    assert code == exit_codes.USAGE
    assert "Traceback" not in err
    d = json.loads(out)
    assert [r["image"] for r in d["images"]] == [good]
    assert d["errors"] == [{"image": name, "error": why} for name, why in bad.items()]
    assert d["written"] == [str(tmp_path / "annotated" / "good_detections.png")]
    # with nothing wrong, the list is there and empty
    code, out, _ = detector(capsys, "detect", good, "--weights", str(tiny_weights), "--json",
                            "--threads", "1")
    assert code == 0 and json.loads(out)["errors"] == []


# ------------------------------------------------------------------- --score-threshold
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-0.01", "1.01", "2", "abc", ""])
@pytest.mark.parametrize("command", ["detect", "evaluate"])
def test_a_score_threshold_outside_0_1_is_refused_before_loading_anything(
        capsys: pytest.CaptureFixture[str], value: str, command: str, tmp_path: Path) -> None:
    missing = tmp_path / "missing.pt"  # parsing fails first: the weights are never looked at
    argv = [command, *(["in.png"] if command == "detect" else []), "--weights", str(missing),
            f"--score-threshold={value}", "--threads", "1"]
    code, out, err = detector(capsys, *argv)
    assert code == exit_codes.USAGE and out == ""
    assert "Traceback" not in err and "not found" not in err
    last = err.strip().splitlines()[-1]  # argparse: the usage line, then the error
    assert last.startswith(f"alpha-n detector {command}: error: argument --score-threshold: ")
    assert repr(value) in last and "[0, 1]" in last


@pytest.mark.parametrize(("text", "value"), [("0", 0.0), ("1", 1.0), ("0.25", 0.25)])
def test_score_thresholds_in_0_1_are_taken(text: str, value: float) -> None:
    assert detector_cmd.score_threshold(text) == value
