"""The RFID Reading System in whole missions: verification, re-calibration, relocation."""

from __future__ import annotations

import math

from alpha_n_daemon import exit_codes
from tests.sim.harness import CALIBRATED, config, make_daemon


async def test_recalibration_keeps_a_drifting_robot_on_its_tags():
    # slip makes odometry drift; every tag read snaps it back
    cfg = config({"simulation": {"seed": 5, "wheel_slip": 0.002, "tag_read_probability": 1.0}})
    daemon = make_daemon(cfg)
    snaps = []
    original = daemon.bus.node_observations.publish

    async def spy(obs):
        snaps.append(obs)
        await original(obs)

    daemon.bus.node_observations.publish = spy
    assert await daemon.run() == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed"
    corrections = [o.correction_m for o in snaps if o.recalibrated]
    assert len(corrections) >= 6
    assert max(corrections) > 0.01  # there was drift to correct ...
    world, pose = daemon.devices.world, daemon.bus.pose.value
    assert math.hypot(world.x - pose.x, world.y - pose.y) < 0.08  # ... and it was corrected


async def test_missed_tags_trigger_relocation_scans_that_find_them():
    # tags that fail to read (60% per pass) on calibrated wheels: every miss is the reader's
    cfg = config({"simulation": {"seed": 2, "wheel_slip": 0.0, "tag_read_probability": 0.6,
                                 **CALIBRATED}})
    daemon = make_daemon(cfg)
    assert await daemon.run() == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed", m.failure
    assert m.relocations >= 1 and m.tags_missed
    # every relocation found its way back to the route
    assert m.visited[0] == "A" and m.visited[-1] == "A" and "F" in m.visited


async def test_relocation_scan_sweeps_at_200_rpm_or_more():
    cfg = config({"simulation": {"seed": 1, "wheel_slip": 0.0, "tag_read_probability": 0.0},
                  "runtime": {"tag_grace_s": 0.5}})
    daemon = make_daemon(cfg)
    commanded, measured = [], []

    async def watch():
        import asyncio
        while True:
            await asyncio.sleep(0.05)
            machine = daemon.executor and daemon.executor.machine
            scan = machine and machine._scan
            command, state = daemon.bus.wheel_commands.value, daemon.bus.wheel_states.value
            if scan and scan.search.sweeping and command is not None:
                commanded.append(max(abs(command.left_rpm), abs(command.right_rpm)))
                if state is not None:
                    measured.append(max(abs(state.left_rpm), abs(state.right_rpm)))

    import asyncio
    watcher = asyncio.create_task(watch())
    await daemon.run()
    watcher.cancel()
    assert len(commanded) > 500 and min(commanded) >= 199.9  # every sweep at the scan RPM
    # ... and the speed loop holds it, but for the moments a lane reverses
    assert sorted(measured)[len(measured) // 2] >= 0.95 * 200


async def test_no_readable_tags_fails_as_lost_within_the_bound_with_motors_stopped():
    cfg = config({"simulation": {"tag_read_probability": 0.0}, "runtime": {"tag_grace_s": 1.0},
                  "rfid": {"relocation_timeout_s": 75}})
    daemon = make_daemon(cfg)
    assert await daemon.run() == exit_codes.MISSION_FAILED
    (m,) = daemon.executor.results
    assert m.status == "failed" and m.failure.startswith("lost:")
    assert m.relocations == 1 and m.visited == []
    assert m.sim_time_s <= 1.0 + 1.0 + 75 + 0.5  # settling, grace, the scan bound
    world = daemon.devices.world
    assert (world.left.duty, world.right.duty) == (0.0, 0.0)


async def test_table1_codes_are_cross_checked_against_the_mission():
    # A-D-E-F: D is just after the source, E just before the destination
    codes = {"A": "00-01-11", "D": "01-01-11", "E": "01-10-11", "F": "00-10-11"}
    cfg = config({"simulation": {"wheel_slip": 0.0, "tag_read_probability": 1.0,
                                 "tag_codes": codes}})
    daemon = make_daemon(cfg)
    assert await daemon.run() == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed"
    assert m.code_mismatches == ["E", "E"]  # E's tag says "middle": it is before the destination
