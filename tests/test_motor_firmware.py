"""The board firmware (firmware/motor_board/motor_board.ino) compiled for the PC with stub
Arduino headers (firmware/motor_board/host_test/) and run against the host's codec: the two
sides of the protocol were written separately, so this checks they agree on the wire."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from alpha_n_daemon.drivers.serial_motor_protocol import (
    FLAG_BOOT,
    FLAG_LINK_WATCHDOG,
    FLAG_RX_ERROR,
    Frame,
    FrameParser,
    Telemetry,
    encode_ping,
    encode_set_speed,
)
from alpha_n_daemon.drivers.serial_motors import BoardClock

HARNESS = Path(__file__).resolve().parent.parent / "firmware" / "motor_board" / "host_test"
START_US = (1 << 32) - 200_000  # the harness's micros() at t = 0


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    compiler = shutil.which("g++")
    if compiler is None:
        pytest.skip("g++ not available to build the firmware harness")
    binary = tmp_path_factory.mktemp("firmware") / "harness"
    subprocess.run(
        [compiler, "-std=gnu++11", "-Wall", "-Wextra", "-Werror", f"-I{HARNESS}",
         "-o", str(binary), str(HARNESS / "harness.cpp")],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return binary


def run(binary: Path, host_bytes: bytes) -> tuple[list[Telemetry], FrameParser]:
    out = subprocess.run(
        [str(binary)], input=host_bytes, capture_output=True, check=True, timeout=30
    )
    parser = FrameParser()
    items = parser.feed(bytes.fromhex(out.stdout.decode().strip()))
    return [Telemetry.decode(i.payload) for i in items if isinstance(i, Frame)], parser


def ms(tel: Telemetry) -> float:
    """Harness time of a telemetry, ms since start (undoing micros()' wrap)."""
    return ((tel.board_time_us - START_US) % (1 << 32)) / 1000.0


def test_firmware_speaks_the_host_protocol(harness: Path) -> None:
    garbled = b"\x00\xaa\x55\x01\x04garb"  # a SET_SPEED whose CRC is the next frame's sync
    tels, parser = run(harness, encode_set_speed(0.5, -0.25) + garbled + encode_ping())
    assert parser.bad_frames == 0 and parser.skipped_bytes == 0
    assert len(tels) == 70  # 100 Hz for 700 ms
    assert [t.seq for t in tels] == list(range(70))
    first = tels[0]
    assert (first.left_duty_permille, first.right_duty_permille) == (500, -250)
    assert not first.flags & FLAG_BOOT
    # the garbled frame was rejected (and took the PING after it down with it)
    assert first.rx_errors == 1 and first.flags & FLAG_RX_ERROR
    assert not tels[1].flags & FLAG_RX_ERROR
    # 10 edges of left channel A, counted forward (commanded +), 2 ms apart
    after_edges = [t for t in tels if 50 <= ms(t) < 240]
    assert after_edges and all(t.left_counts == 10 and t.right_counts == 0 for t in after_edges)
    assert all(t.left_interval_us == 2000 for t in after_edges)
    # no host frame since t = 0: the watchdog stopped both outputs just after 250 ms
    tripped = next(t for t in tels if t.flags & FLAG_LINK_WATCHDOG)
    assert 250 <= ms(tripped) <= 262
    assert (tripped.left_duty_permille, tripped.right_duty_permille) == (0, 0)
    assert all(t.left_duty_permille == 500 for t in tels if ms(t) < 250)
    # the last edge was at 43 ms: its interval is reported until it is 500 ms old
    assert all(t.left_interval_us == 0 for t in tels if ms(t) > 544)
    assert any(t.left_interval_us == 2000 for t in tels if 500 < ms(t) < 543)
    # the host maps the wrapping board clock onto a monotonic one
    clock = BoardClock()
    mapped = [clock.update(t.board_time_us, 100.0 + ms(t) / 1000.0) for t in tels]
    assert all(b - a == pytest.approx(0.01) for a, b in zip(mapped, mapped[1:]))


def test_firmware_boot_state_without_host(harness: Path) -> None:
    tels, _ = run(harness, b"")
    assert all(t.flags & FLAG_BOOT for t in tels)
    assert not any(t.flags & FLAG_LINK_WATCHDOG for t in tels)  # nothing was running
    assert all(t.left_duty_permille == 0 for t in tels)
    # with no command, slot edges count forward (the documented default)
    assert tels[-1].left_counts == 10
