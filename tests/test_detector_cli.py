"""`alpha-n detector evaluate | detect | train` end to end (through the command's own
argument parser, exactly as `alpha-n detector ...` dispatches)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from alpha_n_daemon.commands import detector as detector_cmd
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.model import (
    FasterRCNN,
    builtin_weights_path,
    save_checkpoint,
)
from alpha_n_daemon.detection.training.evaluate import iou_matrix
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from tests.tiny_detector import TINY_CONFIG

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = detector_cmd.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    cfg = DetectorConfig(
        classes=("box", "cone"), width_multiplier=0.125, input_size=72, roi_output_size=3,
        fc_width=32, rpn_pre_nms_top_n_test=200, rpn_post_nms_top_n_test=20, weights=None,
        score_threshold=0.3,
    )
    path = tmp_path_factory.mktemp("w") / "tiny.pt"
    save_checkpoint(path, FasterRCNN(cfg).eval(), cfg)
    return path


def test_evaluate_json_on_a_tiny_set(capsys: pytest.CaptureFixture[str], tiny_weights: Path,
                                     tmp_path: Path) -> None:
    code, out, _ = run_cli(capsys, "evaluate", "--weights", str(tiny_weights), "--synthetic",
                           "4", "--seed", "5", "--json", "--plots", str(tmp_path),
                           "--threads", "1")
    assert code == 0
    d = json.loads(out)
    # the ground truth the command evaluated against, rendered independently here
    ds = SyntheticDataset(4, 5, ("box", "cone"), path_half_width_m=0.20, path_length_m=3.0)
    frames = [ds.frame(i) for i in range(4)]
    n_objects = sum(int((~f.difficult).sum()) for f in frames)
    assert d["n_images"] == 4 and d["classes"] == ["box", "cone"]
    assert 0.0 <= d["map50"] <= 1.0
    assert sum(c["n_gt"] for c in d["detection"]["per_class"].values()) == n_objects
    folds = d["cross_validation"]["folds"]
    assert [f["n_images"] for f in folds] == [2, 2]
    assert sum(f["tp"] + f["fn"] for f in folds) == n_objects
    pb = d["path_blocked"]
    assert pb["n_cases"] == 4
    n_blocked = sum(f.path_blocked for f in frames)
    assert pb["tp"] + pb["pos_cases_missed"] == n_blocked
    assert pb["tn"] + pb["neg_cases_missed"] == 4 - n_blocked
    assert d["path_geometry"] == {"half_width_m": pytest.approx(0.20), "length_m": 3.0}
    for name in ("pr_curves.png", "roc.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG_MAGIC
    # the text report prints the same sections
    code, out, _ = run_cli(capsys, "evaluate", "--weights", str(tiny_weights), "--synthetic",
                           "2", "--seed", "5", "--threads", "1")
    assert code == 0 and "mAP@0.5" in out and "fold 2" in out and "Empiric ROC Area" in out


def _blocked_frame() -> tuple[np.ndarray, np.ndarray, str]:
    """A held-out frame (seed 1000) with a large, fully visible obstacle in the path."""
    ds = SyntheticDataset(60, 1000, DetectorConfig().classes, path_half_width_m=0.20)
    for i in range(len(ds)):
        f = ds.frame(i)
        for box, label, inside, trunc in zip(f.boxes, f.labels, f.in_path, f.truncated):
            area = (box[2] - box[0]) * (box[3] - box[1])
            if inside and not trunc and area > 2500:
                return f.image, box, label
    raise AssertionError("no suitable frame")


def test_detect_json_and_annotated_output(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    assert builtin_weights_path().is_file(), "the shipped model is missing"
    image, box, label = _blocked_frame()
    img_path = tmp_path / "frame.png"
    cv2.imwrite(str(img_path), image)
    out_png = tmp_path / "annotated.png"
    # no --config: the default [detector] section, i.e. the shipped model
    code, out, _ = run_cli(capsys, "detect", str(img_path), "--json", "--out", str(out_png),
                           "--threads", "1")
    assert code == 0
    d = json.loads(out)
    r = d["images"][0]
    assert r["path_blocked"] is True
    hits = [x for x in r["detections"]
            if iou_matrix([x["box"]], [box])[0, 0] >= 0.5 and x["class"] == label]
    assert hits and hits[0]["in_path"] and hits[0]["distance_m"] > 0
    written = cv2.imread(str(out_png))
    assert written is not None and written.shape == image.shape
    assert not np.array_equal(written, image)  # boxes were drawn
    # several images: --out is a folder
    code, out, _ = run_cli(capsys, "detect", str(img_path), str(img_path), "--out",
                           str(tmp_path / "many"), "--threads", "1")
    assert code == 0 and "path BLOCKED" in out
    assert len(list((tmp_path / "many").glob("*.png"))) == 1  # same stem twice: one file


def test_cli_errors_are_one_line(capsys: pytest.CaptureFixture[str], tiny_weights: Path,
                                 tmp_path: Path) -> None:
    code, _, err = run_cli(capsys, "detect", str(tmp_path / "missing.png"), "--weights",
                           str(tiny_weights))
    assert code != 0 and "missing.png: cannot read image" in err
    code, _, err = run_cli(capsys, "evaluate", "--weights", str(tmp_path / "nope.pt"))
    assert code != 0 and "not found" in err
    code, _, err = run_cli(capsys, "train", "--voc", "a", "--coco", "b.json")
    assert code != 0 and "not both" in err
    voc = Path(__file__).parent / "data" / "voc_sample"
    code, _, err = run_cli(capsys, "evaluate", "--weights", str(tiny_weights), "--voc", str(voc))
    assert code != 0 and "unknown class" in err


def test_train_command_smoke(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    cfg_file = tmp_path / "train.toml"
    cfg_file.write_text(TINY_CONFIG)
    code, out, err = run_cli(
        capsys, "train", "--config", str(cfg_file), "--synthetic", "4", "--val", "2",
        "--epochs", "1", "--steps-per-epoch", "1", "--batch-size", "2", "--out",
        str(tmp_path / "run"), "--model-out", str(tmp_path / "m.pt"), "--quiet",
        "--threads", "1")
    assert code == 0, err
    assert "stopped (max epochs) after 1 epochs" in out
    assert (tmp_path / "m.pt").is_file() and (tmp_path / "run" / "training_curves.png").is_file()


def test_train_from_init_weights_keeps_their_architecture(
        capsys: pytest.CaptureFixture[str], tiny_weights: Path, tmp_path: Path) -> None:
    from alpha_n_daemon.detection.model import load_checkpoint

    code, _, err = run_cli(
        capsys, "train", "--init-weights", str(tiny_weights), "--synthetic", "4", "--val", "2",
        "--epochs", "1", "--steps-per-epoch", "1", "--batch-size", "2", "--out",
        str(tmp_path / "run"), "--model-out", str(tmp_path / "m.pt"), "--quiet",
        "--threads", "1")
    assert code == 0, err
    before, cfg_before, _ = load_checkpoint(tiny_weights)
    after, cfg_after, extra = load_checkpoint(tmp_path / "m.pt")
    # no --config: the built-in defaults would be a different network; the start's is kept
    assert cfg_after == cfg_before and cfg_after.classes == ("box", "cone")
    assert extra["data"]["init_weights"] == str(tiny_weights)
    w0, w1 = before.state_dict(), after.state_dict()
    assert w0.keys() == w1.keys()
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)  # it trained from there

    # (--threads 1 as above: torch's thread count is per process, the suite's other tests
    # expect it left alone)
    code, _, err = run_cli(capsys, "train", "--init-weights", str(tiny_weights), "--resume",
                           "--out", str(tmp_path / "run"), "--threads", "1")
    assert code != 0 and "exclude each other" in err
    code, _, err = run_cli(capsys, "train", "--init-weights", str(tmp_path / "nope.pt"),
                           "--threads", "1")
    assert code != 0 and "--init-weights" in err and "not found" in err

