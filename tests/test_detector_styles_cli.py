"""The leave-one-style-out protocol through the CLI: `evaluate --styles` reports each style
family's own held-out set next to the in-domain one (shipped model, a handful of images),
and `train --train-styles` records which families a model saw, so `evaluate` can tell a
held-out family from a trained one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from alpha_n_daemon.commands import detector as detector_cmd
from alpha_n_daemon.detection.model import load_checkpoint
from alpha_n_daemon.detection.training.plain_scenes import PLAIN_STYLE, PlainSceneDataset
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.detection.training.synth_styles import DEFAULT_STYLE, STYLE_FAMILIES
from tests.tiny_detector import TINY_CONFIG

# The commands set torch's global thread count: give it back as found, for the tests after.
pytestmark = pytest.mark.usefixtures("one_torch_thread")



def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = detector_cmd.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_family_names_match_the_modules() -> None:
    # spelled out in the command module (its parser is built for `alpha-n run` too, which
    # must not import the generator): they must stay the generator's
    assert detector_cmd.GENERATOR_STYLES == STYLE_FAMILIES
    assert detector_cmd.DEFAULT_STYLE == DEFAULT_STYLE
    assert detector_cmd.PLAIN_STYLE == PLAIN_STYLE


def test_evaluate_styles_with_the_shipped_model(capsys: pytest.CaptureFixture[str]) -> None:
    # no --config: the default [detector] section, i.e. the shipped model (trained on the
    # generator's four looks, never on the independent drawer's `plain`)
    code, out, err = run_cli(capsys, "evaluate", "--synthetic", "3", "--seed", "1000",
                             "--styles", "flat,low_light,degraded,plain", "--style-images",
                             "3", "--json", "--threads", "1")
    assert code == 0, err
    d = json.loads(out)
    for key in ("n_images", "classes", "map50", "detection", "cross_validation",
                "path_blocked", "path_geometry", "plots", "seconds_per_image"):
        assert key in d  # the in-domain report as before
    assert d["n_images"] == 3
    four = ["textured", "flat", "low_light", "degraded"]
    assert d["in_domain_styles"] == four and d["trained_styles"] == four
    fams = d["style_families"]
    assert list(fams) == ["flat", "low_light", "degraded", "plain"]
    in_domain_blocked = d["path_blocked"]["tp"] + d["path_blocked"]["pos_cases_missed"]
    plain = PlainSceneDataset(3, 1000, path_half_width_m=0.20, path_length_m=3.0)
    plain_frames = [plain.frame(i) for i in range(3)]
    for name, r in fams.items():
        assert r["style"] == name and r["seed"] == 1000 and r["n_images"] == 3
        assert r["seen_in_training"] is (name != "plain")
        pb = r["path_blocked"]
        assert pb["n_cases"] == 3 and pb["tp"] + pb["pos_cases_missed"] == r["n_blocked"]
        assert r["path_accuracy"] == pytest.approx(pb["accuracy"])
        assert r["path_recall"] == pb["recall"] and "precision" in pb
        assert (r["map50"] is None) == (r["n_objects"] == 0)
        assert sum(c["n_gt"] for c in r["detection"]["per_class"].values()) == r["n_objects"]
        if name == "plain":
            assert r["n_blocked"] == sum(f.path_blocked for f in plain_frames)
            assert r["n_objects"] == sum(int((~f.difficult).sum()) for f in plain_frames)
        else:  # the generator's families restyle the in-domain set's layouts
            assert r["n_blocked"] == in_domain_blocked
    # the text report: the usual sections, then one line per family
    code, out, err = run_cli(capsys, "evaluate", "--synthetic", "2", "--seed", "1000",
                             "--styles", "plain", "--threads", "1")
    assert code == 0, err
    assert "mAP@0.5" in out and "Empiric ROC Area" in out
    assert "trained on: textured, flat, low_light, degraded" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines()
            if line.startswith(("  in-domain", "  plain"))}
    assert rows["in-domain"][1:3] == ["(textured+flat+low_light+degraded)", "yes"]
    assert rows["plain"][1:3] == ["no", "2"]


def test_train_styles_leave_one_out(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(TINY_CONFIG)
    model = tmp_path / "m.pt"
    code, out, err = run_cli(
        capsys, "train", "--config", str(cfg_file), "--synthetic", "4", "--val", "2",
        "--train-styles", "flat,low_light", "--camera-jitter", "--epochs", "1",
        "--steps-per-epoch", "2",
        "--batch-size", "2", "--out", str(tmp_path / "run"), "--model-out", str(model),
        "--quiet", "--threads", "1")
    assert code == 0, err
    assert "stopped (max epochs) after 1 epochs" in out
    data = load_checkpoint(model)[2]["data"]
    assert data["styles"] == ["flat", "low_light"] and data["seen_styles"] == ["flat", "low_light"]
    assert data["camera_jitter"] == {"height_m": [0.10, 0.35], "pitch_deg": [0.0, 15.0]}
    # the held-out family is reported as unseen, the trained ones as seen, and the
    # in-domain set is drawn from the trained families
    code, out, err = run_cli(capsys, "evaluate", "--weights", str(model), "--synthetic", "2",
                             "--styles", "textured,flat,plain", "--style-images", "2", "--json",
                             "--threads", "1")
    assert code == 0, err
    d = json.loads(out)
    assert d["in_domain_styles"] == ["flat", "low_light"]
    seen = {k: v["seen_in_training"] for k, v in d["style_families"].items()}
    assert seen == {"textured": False, "flat": True, "plain": False}


def test_training_sets_come_from_the_chosen_families() -> None:
    settings = detector_cmd._load_cfg(None)
    path = detector_cmd._path_geometry(
        detector_cmd.argparse.Namespace(path_half_width=None, path_length=3.0), settings)
    ds = detector_cmd._synthetic(6, 0, settings, path, ("box",), ("flat", "degraded"))
    assert isinstance(ds, SyntheticDataset)
    assert [ds[i].meta["style"] for i in range(3)] == ["flat", "degraded", "flat"]


def test_style_option_errors(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, "train", "--train-styles", "textured,plain", "--synthetic",
                           "2", "--val", "1", "--threads", "1")
    assert code != 0 and "unknown style family 'plain'" in err
    code, _, err = run_cli(capsys, "evaluate", "--styles", "sepia", "--threads", "1")
    assert code != 0 and "unknown style family 'sepia'" in err
    voc = Path(__file__).parent / "data" / "voc_sample"
    code, _, err = run_cli(capsys, "train", "--voc", str(voc), "--skip-unknown",
                           "--train-styles", "flat", "--threads", "1")
    assert code != 0 and "--train-styles applies to synthetic scenes" in err
