"""The CLI as a user runs it: exit codes and output, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from alpha_n_daemon.cli import main
from tests.maps import map_toml

REPO = Path(__file__).resolve().parents[1]
CONFIG = str(REPO / "config.toml")


def test_check_config_ok(capsys):
    assert main(["check-config", CONFIG]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "OK" in out[0] and "8 nodes" in out[0]


def test_check_config_invalid_lists_problems(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(map_toml([("A", 0, 0), ("B", 1, 1)], [("A", "B"), ("A", "Q", -1)]))
    with pytest.raises(SystemExit) as info:
        main(["check-config", str(bad)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "map.edges[1].weight_m: must be a positive number" in err
    assert "Traceback" not in err


def test_check_config_syntax_error_in_subprocess(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[map]\ncell_size_m = = 1\n")
    proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "check-config", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "line 2" in proc.stderr and "Traceback" not in proc.stderr


def test_plan_json(capsys):
    assert main(["plan", "--config", CONFIG, "--from", "A", "--to", "F", "--heading", "N",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["route"] == ["A", "D", "E", "F"] and result["cost_m"] == 19
    assert result["moves"][0] == {"from": "A", "to": "D", "heading": "S", "cells": 6,
                                  "length_m": 6.0, "turn": "about"}


def test_plan_human(capsys):
    assert main(["plan", "-c", CONFIG, "--from", "F", "--to", "A"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("route F -> E -> D -> A  cost 19 m")


@pytest.mark.parametrize("args,message", [
    (["--from", "A", "--to", "Z"], "error: unknown destination node 'Z'"),
])
def test_plan_errors_exit_2_one_line(capsys, args, message):
    assert main(["plan", "-c", CONFIG, *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err == message


def test_plan_no_route(tmp_path, capsys):
    cfg = tmp_path / "oneway.toml"
    cfg.write_text(map_toml([("A", 0, 0), ("B", 0, 2)], [("A", "B", None, False)]))
    assert main(["plan", "-c", str(cfg), "--from", "B", "--to", "A"]) == 2
    assert capsys.readouterr().err.strip() == "error: no route from 'B' to 'A'"
