"""SerialMotorDriver and its protocol against a simulated motor board behind a pty."""

from __future__ import annotations

import binascii
import random
import struct
import threading
import time
from collections.abc import Iterator

import pytest
from structlog.testing import capture_logs

from alpha_n_daemon.drivers.base import DeviceMissingError, DriverError
from alpha_n_daemon.drivers.serial_motor_protocol import (
    FLAG_BOOT,
    FLAG_HOST_STOP,
    FLAG_LINK_WATCHDOG,
    BadFrame,
    Frame,
    FrameParser,
    Telemetry,
    crc16_ccitt,
    encode_ping,
    encode_set_speed,
    encode_stop,
)
from alpha_n_daemon.drivers.serial_motors import BoardClock, MotorLinkError, SerialMotorDriver
from alpha_n_daemon.motors.config import MotorsConfig
from tests.fakes.serial_board import SimulatedMotorBoard
from tests.motor_loop import hold_report, run_speed_loop


def config(port: str, **serial: object) -> MotorsConfig:
    return MotorsConfig(driver="serial", serial={"port": port, **serial})


def wait_until(predicate, timeout: float = 1.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.fixture
def board() -> Iterator[SimulatedMotorBoard]:
    with SimulatedMotorBoard(seed=1) as b:
        yield b


@pytest.fixture
def driver(board: SimulatedMotorBoard) -> Iterator[SerialMotorDriver]:
    d = SerialMotorDriver.from_config(config(board.port_path))
    yield d
    d.close()


# --------------------------------------------------------------------------- protocol


def test_crc_and_frame_layout() -> None:
    assert crc16_ccitt(b"123456789") == 0x29B1  # the CRC-16/CCITT-FALSE check value
    rng = random.Random(3)
    for _ in range(20):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
        assert crc16_ccitt(data) == binascii.crc_hqx(data, 0xFFFF)
    frame = encode_set_speed(0.5, -0.25)
    body = bytes([0x01, 0x04]) + struct.pack("<hh", 500, -250)
    assert frame == b"\xaa\x55" + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))
    assert encode_stop()[:4] == b"\xaa\x55\x02\x00" and len(encode_stop()) == 6
    assert encode_ping()[:4] == b"\xaa\x55\x03\x00"
    assert encode_set_speed(1.7, -3.0)[4:8] == struct.pack("<hh", 1000, -1000)
    # the examples in docs/serial-motor-protocol.md
    assert encode_stop().hex(" ") == "aa 55 02 00 6d 7b"
    assert encode_ping().hex(" ") == "aa 55 03 00 5c 48"
    example = Telemetry(1, 0, 1_000_000, 400, -400, 7500, 7500, 600, -600, 0).encode()
    assert example.hex(" ") == (
        "aa 55 81 1d 01 00 00 40 42 0f 00 90 01 00 00 70 fe ff ff 4c 1d 00 00 "
        "4c 1d 00 00 58 02 a8 fd 00 00 f6 26"
    )


def test_parser_resynchronises_after_garbage() -> None:
    tel = Telemetry(7, 0, 4_000_000_000, 123, -45, 2500, 0, 600, -600, 0)
    good = tel.encode()
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0xFF
    false_sync = b"\xaa\x55\x81\xf0"  # impossible length 240
    stream = b"\x00\x13\xaa" + false_sync + bytes(bad_crc) + good + b"\xaa\x55\x81" + good
    parser = FrameParser()
    items = []
    for byte in stream:  # one byte at a time, the worst case for a parser
        items += parser.feed(bytes([byte]))
    frames = [i for i in items if isinstance(i, Frame)]
    assert [Telemetry.decode(f.payload) for f in frames] == [tel, tel]
    assert parser.bad_length == 2  # the false sync, and "aa 55 81" + "aa" read as length 170
    assert parser.bad_crc >= 1
    assert parser.skipped_bytes > 0
    # fed in one go the result is the same
    whole = FrameParser()
    assert [i for i in whole.feed(stream) if isinstance(i, Frame)] == frames
    # a frame that starts inside a rejected one is still found
    hidden = FrameParser()
    out = hidden.feed(b"\xaa\x55\x81\x19" + good + b"\x00" * 40)
    assert Frame(0x81, good[4:-2]) in out and any(isinstance(i, BadFrame) for i in out)


def test_wrong_size_for_type_is_rejected() -> None:
    from alpha_n_daemon.drivers.serial_motor_protocol import encode_frame

    parser = FrameParser()
    out = parser.feed(encode_frame(0x81, b"\x00" * 5))
    assert out == [BadFrame("size", 0x81)] and parser.bad_size == 1


def test_board_clock_maps_and_unwraps() -> None:
    clock = BoardClock(window_s=2.0)
    rng = random.Random(5)
    offset = 1000.0  # host time = board time + offset
    start_us = (1 << 32) - 50_000  # the board's clock wraps after 5 frames
    results = []
    for k in range(300):
        board_us = start_us + k * 10_000  # unwrapped
        sampled_host = board_us / 1e6 + offset
        delay = 0.0005 if k % 7 == 0 else 0.001 + 0.02 * rng.random()  # jittery, some fast
        mapped = clock.update(board_us % (1 << 32), sampled_host + delay)
        results.append((mapped, sampled_host))
    assert all(b[0] >= a[0] for a, b in zip(results, results[1:]))  # monotonic
    # after the first fast frame: within the least delay (0.5 ms), not the 20 ms jitter
    assert max(abs(mapped - true) for mapped, true in results[7:]) <= 0.0005 + 1e-9
    clock.reset()
    assert clock.update(5_000, 2000.0) == pytest.approx(2000.0)


def test_sampled_at_tracks_the_board(board: SimulatedMotorBoard, driver: SerialMotorDriver) -> None:
    time.sleep(0.3)
    errors = []
    for _ in range(10):
        time.sleep(0.013)
        driver.read_encoders()
        tel = driver.last_telemetry
        # the fake board's clock: micros = (t - t0) * (1 + clock_error), wrapped
        board_s = tel.board_time_us / 1e6 / (1 + board.clock_error)
        host = board._t0 + board_s  # noqa: SLF001
        while host < time.monotonic() - 100:  # undo the wrap
            host += (1 << 32) / 1e6 / (1 + board.clock_error)
        errors.append(abs(driver.sampled_at - host))
    assert sorted(errors)[5] < 0.005, errors  # median within 5 ms


# --------------------------------------------------------------------------- the link


class ScriptedPort:
    """A serial.Serial stand-in: serves queued bytes, records what is written."""

    def __init__(self, incoming: bytes) -> None:
        self.incoming = bytearray(incoming)
        self.written = bytearray()
        self.closed = False

    @property
    def in_waiting(self) -> int:
        return len(self.incoming)

    def read(self, size: int = 1) -> bytes:
        if not self.incoming:
            time.sleep(0.005)  # like a read timeout
        chunk = bytes(self.incoming[:size])
        del self.incoming[:size]
        return chunk

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def close(self) -> None:
        self.closed = True


def test_injected_port_object() -> None:
    tel = Telemetry(0, 0, 5_000, 12, -7, 0, 3000, 0, 0, 0)
    port = ScriptedPort(b"noise" + tel.encode())
    driver = SerialMotorDriver.from_config(config("/dev/unused"), serial_port=port)
    reading = driver.read_encoders()
    assert (reading.left_counts, reading.right_counts) == (12, -7)
    assert reading.left_edge_interval_s is None and reading.right_edge_interval_s == 0.003
    driver.set_outputs(0.25, -1.0)
    assert bytes(port.written) == encode_set_speed(0.25, -1.0)
    driver.close()
    assert port.closed and bytes(port.written).endswith(encode_stop())
    assert driver.stats.skipped_bytes == 5


def test_set_outputs_reach_the_board(board: SimulatedMotorBoard, driver: SerialMotorDriver) -> None:
    driver.set_outputs(0.5, -0.25)
    assert wait_until(lambda: board.duty(0) == 0.5 and board.duty(1) == -0.25)
    assert wait_until(lambda: driver.last_telemetry.left_duty_permille == 500)
    assert not driver.last_telemetry.flags & FLAG_BOOT
    time.sleep(0.2)
    reading = driver.read_encoders()
    assert reading.left_counts > 0 > reading.right_counts
    assert reading.left_counts == board.wheels[0].counts or wait_until(
        lambda: driver.read_encoders().left_counts >= reading.left_counts
    )
    assert driver.counts_per_wheel_rev == 40.0


def test_inverted_wheel(board: SimulatedMotorBoard) -> None:
    cfg = MotorsConfig(driver="serial", serial={"port": board.port_path}, left={"inverted": True})
    driver = SerialMotorDriver.from_config(cfg)
    try:
        driver.set_outputs(0.6, 0.6)
        assert wait_until(lambda: board.duty(0) == -0.6 and board.duty(1) == 0.6)
        time.sleep(0.25)
        reading = driver.read_encoders()
        assert board.wheels[0].counts < 0 and reading.left_counts > 0 and reading.right_counts > 0
    finally:
        driver.close()


def test_closed_loop_holds_200_rpm_through_load_step(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    cfg = config(board.port_path)

    def load(t: float) -> None:
        if t >= 1.5:
            board.set_load(0.3)

    trace = run_speed_loop(driver, cfg, lambda t: 200.0, 3.2, board.true_rpm, load)
    driver.stop()
    before = hold_report(trace, 0.9, 1.5, 200.0)
    after = hold_report(trace, 2.2, 3.2, 200.0)
    info = f"before {before} after {after} stats {driver.stats}"
    for report in (before, after):
        assert report["mean"] == pytest.approx(200.0, rel=0.02), info
        assert report["estimate_mean"] == pytest.approx(200.0, rel=0.05), info
        assert report["worst_block"] <= 0.05 * 200.0, info
    assert board.rx_frames[0x01] >= len(trace)


def test_dead_link_raises_and_board_stops_itself(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    driver.set_outputs(0.6, 0.6)
    time.sleep(0.3)
    driver.read_encoders()
    board.go_silent()  # cable cut: nothing gets through either way
    t_cut = time.monotonic()
    with pytest.raises(MotorLinkError, match="no valid telemetry"):
        for _ in range(100):  # the speed loop keeps commanding into the void
            driver.set_outputs(0.6, 0.6)
            driver.read_encoders()
            time.sleep(0.02)
    assert time.monotonic() - t_cut <= driver.link_timeout_s + 0.1
    # the board saw no valid frame for its own timeout and cut its outputs
    assert wait_until(lambda: board.duty(0) == 0.0 and board.duty(1) == 0.0, timeout=0.5)
    assert board.watchdog_trips == 1 and board.flags & FLAG_LINK_WATCHDOG
    speed = board.true_rpm(0)
    time.sleep(0.1)
    assert board.true_rpm(0) < speed  # coasting down
    driver.stop()  # best effort on a dead link: must not raise
    # the cable is back: the next command revives the link
    board.resume()
    driver.set_outputs(0.4, 0.4)
    assert wait_until(lambda: board.duty(0) == 0.4)
    assert driver.wait_for_telemetry(0.5)
    assert wait_until(lambda: not driver.last_telemetry.flags & FLAG_LINK_WATCHDOG)
    driver.read_encoders()


def test_silent_host_trips_board_watchdog(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    driver.set_outputs(0.5, 0.5)
    t_last = time.monotonic()
    assert wait_until(lambda: board.duty(0) == 0.5)
    # the host stops sending (a hung speed loop); telemetry keeps coming
    assert wait_until(lambda: board.duty(0) == 0.0, timeout=1.0)
    elapsed = time.monotonic() - t_last
    assert board.link_timeout_s - 0.02 <= elapsed <= board.link_timeout_s + 0.15
    assert wait_until(lambda: driver.last_telemetry.flags & FLAG_LINK_WATCHDOG)
    driver.read_encoders()  # the link itself is fine


def test_garbage_and_bad_checksums_are_survived_and_counted(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    driver.set_outputs(0.3, 0.3)
    time.sleep(0.05)
    before = driver.stats
    board.send_garbage(300)
    board.corrupt_telemetry(3)
    for _ in range(15):
        driver.set_outputs(0.3, 0.3)
        time.sleep(0.02)
        driver.read_encoders()  # never raises: 3 bad frames < max_bad_frames
    after = driver.stats
    assert after.bad_crc - before.bad_crc >= 3
    assert after.skipped_bytes > before.skipped_bytes
    assert after.telemetry - before.telemetry >= 20  # telemetry resumed after each
    assert after.consecutive_bad == 0


def test_too_many_bad_frames_is_a_dead_link(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    board.corrupt_telemetry(1000)
    assert wait_until(lambda: driver.stats.consecutive_bad >= driver.max_bad_frames, timeout=0.5)
    with pytest.raises(MotorLinkError, match="corrupt frames in a row"):
        driver.read_encoders()


def test_dropped_bytes_lose_frames_not_the_link(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    board.drop_tx_bytes(0.01)  # about one telemetry frame in four loses a byte
    for _ in range(25):
        driver.set_outputs(0.3, 0.3)
        time.sleep(0.02)
        driver.read_encoders()
    stats = driver.stats
    assert stats.telemetry_lost > 0
    assert stats.bad_crc + stats.bad_length + stats.bad_size > 0


def test_board_restart_keeps_counts_continuous(
    board: SimulatedMotorBoard, driver: SerialMotorDriver
) -> None:
    for _ in range(10):
        driver.set_outputs(0.6, 0.6)
        time.sleep(0.02)
    before = driver.read_encoders().left_counts
    board.reboot()
    assert wait_until(lambda: driver.last_telemetry.flags & FLAG_BOOT)
    for _ in range(5):
        driver.set_outputs(0.6, 0.6)
        time.sleep(0.02)
    assert wait_until(lambda: not driver.last_telemetry.flags & FLAG_BOOT)
    after = driver.read_encoders().left_counts
    assert after >= before  # no jump back to zero
    assert driver.stats.board_resets == 1


def test_stop_and_close(board: SimulatedMotorBoard) -> None:
    driver = SerialMotorDriver.from_config(config(board.port_path))
    driver.set_outputs(0.7, -0.7)
    assert wait_until(lambda: board.duty(0) == 0.7)
    driver.stop()
    assert wait_until(lambda: board.duty(0) == 0.0 and board.duty(1) == 0.0)
    assert wait_until(lambda: driver.last_telemetry.flags & FLAG_HOST_STOP)
    driver.set_outputs(0.7, -0.7)
    assert wait_until(lambda: board.duty(0) == 0.7)
    driver.close()  # sends STOP on the way out
    assert wait_until(lambda: board.duty(0) == 0.0 and board.duty(1) == 0.0)
    assert board.rx_frames[0x02] == 2
    driver.stop()
    driver.close()
    with pytest.raises(DriverError):
        driver.read_encoders()
    with pytest.raises(DriverError):
        driver.set_outputs(0.1, 0.1)


def test_stop_on_a_vanished_port_does_not_raise(board: SimulatedMotorBoard) -> None:
    driver = SerialMotorDriver.from_config(config(board.port_path))
    driver._port.close()  # the USB adapter was pulled out  # noqa: SLF001
    driver.stop()
    with pytest.raises(MotorLinkError):
        driver.set_outputs(0.2, 0.2)
    driver.close()


def test_silent_board_at_start_is_missing() -> None:
    with SimulatedMotorBoard() as board:
        board.go_silent()
        start = time.monotonic()
        with pytest.raises(DeviceMissingError, match="no valid telemetry within 0.3 s"):
            SerialMotorDriver.from_config(config(board.port_path, connect_timeout_s=0.3))
        assert time.monotonic() - start < 1.0


def test_absent_port_is_missing() -> None:
    with pytest.raises(DeviceMissingError, match="/dev/does-not-exist"):
        SerialMotorDriver.from_config(config("/dev/does-not-exist"))


# --------------------------------------------------------------------------- threads
# stop() is called on the event loop's thread (supervisor, speed loop) while set_outputs runs on
# the motor worker's thread: drivers/base.py makes stop() safe from any thread.


class _SplitWritePort:
    """A real pyserial port whose writes go out in two pieces with the GIL given up in
    between (as pyserial's own write may be preempted), counting frames by type; `on_write`
    runs once, after the next complete write."""

    def __init__(self, port) -> None:  # type: ignore[no-untyped-def]
        self._port = port
        self.sent: dict[int, int] = {}
        self.on_write = None

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self._port, name)

    def write(self, data: bytes) -> int:
        self._port.write(data[:3])
        time.sleep(0)
        self._port.write(data[3:])
        self.sent[data[2]] = self.sent.get(data[2], 0) + 1
        hook, self.on_write = self.on_write, None
        if hook is not None:
            hook()
        return len(data)


def _split_port_driver(board: SimulatedMotorBoard) -> tuple[SerialMotorDriver, _SplitWritePort]:
    import serial

    cfg = config(board.port_path)
    link = cfg.serial
    port = _SplitWritePort(serial.Serial(link.port, link.baud, timeout=link.timeout_s,
                                         write_timeout=link.write_timeout_s))
    return SerialMotorDriver.from_config(cfg, serial_port=port), port


def test_hammering_stop_from_one_thread_while_another_drives(board: SimulatedMotorBoard) -> None:
    driver, port = _split_port_driver(board)
    errors: list[BaseException] = []
    done = threading.Event()

    def drive() -> None:
        try:
            for i in range(1500):
                duty = 0.3 if i % 2 else -0.3
                driver.set_outputs(duty, -duty)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)
        finally:
            done.set()

    def hammer() -> None:
        try:
            while not done.is_set():
                driver.stop()
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=drive), threading.Thread(target=hammer)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors and not any(t.is_alive() for t in threads)
    driver.stop()
    sent = port.sent[0x01] + port.sent[0x02]
    # every frame arrived whole: no bytes of one frame inside another
    assert wait_until(lambda: board.rx_frames.get(0x01, 0) + board.rx_frames.get(0x02, 0) == sent,
                      timeout=5.0)
    assert board.rx_errors == 0
    assert port.sent[0x01] == 1500 and port.sent[0x02] > 1
    assert wait_until(lambda: board.duty(0) == 0.0 and board.duty(1) == 0.0)
    driver.close()


def test_stop_racing_close_is_quiet(board: SimulatedMotorBoard) -> None:
    # A stop from the loop thread while close() runs on the worker: it used to pass the
    # closed check, wait for close's STOP, then write to the port close() had just closed.
    driver, port = _split_port_driver(board)
    stopper = threading.Thread(target=driver.stop)

    def race() -> None:  # after close's STOP went out, before the driver is marked closed
        stopper.start()
        stopper.join(timeout=0.3)

    port.on_write = race
    with capture_logs() as logs:
        driver.close()
        stopper.join(timeout=5)
    assert not stopper.is_alive()
    assert [e for e in logs if e["log_level"] in ("warning", "error")] == []
    assert port.sent == {0x02: 1}  # close's STOP only
