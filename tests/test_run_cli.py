"""`alpha-n run` as a process: the report, JSON logs, exit codes, SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.cli_helpers import cpu_over

REPO = Path(__file__).resolve().parents[1]


def alpha_n(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "alpha_n_daemon", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=120, **kwargs)


def test_run_shipped_config_writes_the_report_and_json_logs(tmp_path):
    report = tmp_path / "r.json"
    proc = alpha_n("run", "--report", str(report), "--log-format", "json")
    assert proc.returncode == 0, proc.stderr
    (m,) = json.loads(report.read_text())["missions"]
    assert set(m) >= {"source", "destination", "route", "return_route", "visited", "status",
                      "failure", "sim_time_s", "distance_m", "collisions"}
    assert m["status"] == "completed" and m["failure"] is None
    assert m["sim_time_s"] >= 180 and m["collisions"] == 0
    assert m["visited"][0] == "A"
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert all({"event", "timestamp", "level"} <= set(line) for line in lines)
    events = [line["event"] for line in lines]
    start, end = events.index("mission_started"), events.index("mission_completed")
    assert all("mission_id" in line for line in lines[start:end + 1])
    assert len({line["mission_id"] for line in lines[start:end + 1]}) == 1
    assert "mission_id" not in lines[0]  # daemon_started: before the mission


def test_run_with_a_bad_config_exits_2_and_moves_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "config.toml").read_text().replace("cruise_speed_mps = 0.3",
                                                             "cruise_speed_mps = -1"))
    proc = alpha_n("run", "--config", str(bad), "--log-format", "json")
    assert proc.returncode == 2
    assert "\n  robot.cruise_speed_mps: " in proc.stderr  # the key, then what is wrong
    assert "Traceback" not in proc.stderr
    assert "daemon_started" not in proc.stdout  # no driver was built, no task started


def test_sigterm_in_real_time_stops_motors_and_exits_0(tmp_path):
    cfg = tmp_path / "real.toml"
    cfg.write_text((REPO / "config.toml").read_text().replace('time = "virtual"', 'time = "real"'))
    proc = subprocess.Popen([sys.executable, "-m", "alpha_n_daemon", "run", "--config", str(cfg),
                             "--log-format", "json"], stdout=subprocess.PIPE, text=True, cwd=REPO)
    lines = []
    deadline = time.monotonic() + 60
    try:
        for raw in proc.stdout:
            lines.append(json.loads(raw))
            if lines[-1]["event"] == "mission_started":
                time.sleep(1.0)  # let it drive a little
                os.kill(proc.pid, signal.SIGTERM)
                break
            assert time.monotonic() < deadline
        rest, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    lines += [json.loads(raw) for raw in rest.splitlines()]
    assert proc.returncode == 0
    stops = [line for line in lines if line["event"] == "motors_stopped"]
    assert stops[0]["reason"] == "signal SIGTERM"
    events = [line["event"] for line in lines]
    assert events.index("motors_stopped") < events.index("daemon_stopping")


def test_an_idle_simulated_daemon_is_idle_and_exits_0_on_sigterm(tmp_path):
    # exit_when_done = false: after its missions the daemon stays up. In virtual time the
    # clock used to race ahead through the idle speed loop and pollers: 100 % of a core.
    cfg = tmp_path / "stay.toml"
    cfg.write_text((REPO / "config.toml").read_text().replace("# exit_when_done = true",
                                                             "exit_when_done = false"))
    assert "\nexit_when_done = false" in cfg.read_text()
    proc = subprocess.Popen([sys.executable, "-m", "alpha_n_daemon", "run", "--config", str(cfg),
                             "--log-format", "json"], stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        for raw in proc.stdout:
            if json.loads(raw)["event"] == "missions_done":
                break
        cpu, wall = cpu_over(proc.pid, 0.5, 2.0)
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert cpu < 0.15 * wall  # about 3 % here; leave room for a loaded CI machine
    assert proc.returncode == 0  # a stopped service, whatever its missions did
    stopped = [json.loads(line) for line in rest.splitlines()][-1]
    assert stopped["event"] == "daemon_stopped" and stopped["exit_code"] == 0
