"""Two wheels on a microcontroller motor board over a serial link (docs/serial-motor-protocol.md).

The board (firmware/motor_board/motor_board.ino) does the timing-critical work: PWM,
counting encoder edges in interrupts, timing edges in microseconds. The host sends
SET_SPEED each speed-loop period and reads TELEMETRY, which the board sends at a fixed rate.

Safety is split in two:
- the board stops its motors by itself when no valid frame has arrived for its link timeout
  (250 ms in the reference firmware), so a dead host or cable never leaves the wheels turning.
  This driver sends nothing on its own (no background heartbeat): the board's watchdog then
  measures the liveness of the speed loop itself, not of a helper thread;
- on the host, `read_encoders()` raises `MotorLinkError` when no valid telemetry came for
  `link_timeout_s`, when `max_bad_frames` corrupt frames arrived in a row, or when the port
  failed, and the speed loop turns that into a fault.

A reader thread parses the byte stream (resynchronising after garbage) and keeps the newest
telemetry; every other call runs on the caller's thread. Writes are whole frames under one
lock, so `stop()` from any thread (the event loop's, while the worker thread sends
SET_SPEED) never interleaves its bytes with another frame's, and it cannot race `close()`:
once close has sent its STOP and marked the driver closed, a stop is a no-op instead of a
write on a port being closed.

Telemetry reaches the host late by a varying amount (USB-serial adapters deliver in chunks
every few ms, threads get scheduled late), so the receive time is a poor timestamp for the
counts: over a 0.1 s RPM window, 20 ms of jitter is a 20 % error. Each telemetry therefore
carries the board's own microsecond clock, and `BoardClock` maps it onto the host's
monotonic clock; `sampled_at` after `read_encoders()` is when those counts were taken and
`sample_age_s` how old they were on return (for a caller on another clock). `inverted` wheels
are handled here, the board knows nothing of them. When the board restarts (FLAG_BOOT
reappears, its counts start again at 0) the driver keeps its counts continuous and counts the
restart.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import structlog

from alpha_n_daemon.drivers.base import DeviceMissingError, DriverError, EncoderReading, MotorDriver
from alpha_n_daemon.drivers.gpio_motors import check_duty
from alpha_n_daemon.drivers.serial_motor_protocol import (
    FLAG_BOOT,
    MSG_TELEMETRY,
    BadFrame,
    FrameParser,
    Telemetry,
    encode_ping,
    encode_set_speed,
    encode_stop,
)
from alpha_n_daemon.motors.config import MotorsConfig

log = structlog.get_logger(__name__)


def _serial_timeout() -> type[Exception]:
    import serial  # pyserial is a core dependency; imported lazily like the rest of this module

    return serial.SerialTimeoutException


class MotorLinkError(DriverError):
    """The motor board's link is down: silent, garbled or the port failed."""


class BoardClock:
    """Maps the board's wrapping microsecond clock onto the host's monotonic clock.

    Every telemetry gives `host_receive_time - board_time = offset + delay`, the delay being
    positive and jittery. The smallest value over the last `window_s` is the best estimate of
    the offset (the frame that was delayed least); a window of a few seconds follows the
    drift between the board's crystal and the host clock (100 ppm is 0.2 ms per 2 s).
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        """Forget the mapping (the board restarted: its clock began again at 0)."""
        self._last_us: int | None = None
        self._board_s = 0.0  # unwrapped board time of the last sample, s
        # (receive time, offset), offsets ascending
        self._candidates: deque[tuple[float, float]] = deque()
        self._last_mapped = float("-inf")

    def update(self, board_time_us: int, received_at: float) -> float:
        """Add one telemetry's board time and receive time; return its host sample time
        (never earlier than the previous one, never later than `received_at`)."""
        if self._last_us is None:
            self._board_s = board_time_us / 1e6
        else:
            step = (board_time_us - self._last_us) & 0xFFFFFFFF
            if step >= 1 << 31:  # the board's clock went backwards: a restart we missed
                self.reset()
                self._board_s = board_time_us / 1e6
            else:
                self._board_s += step / 1e6
        self._last_us = board_time_us
        offset = received_at - self._board_s
        candidates = self._candidates
        while candidates and candidates[-1][1] >= offset:
            candidates.pop()
        candidates.append((received_at, offset))
        while received_at - candidates[0][0] > self.window_s:
            candidates.popleft()
        # A newly found smaller offset must not move a sample before the previous one.
        self._last_mapped = max(self._last_mapped, self._board_s + candidates[0][1])
        return self._last_mapped


class SerialPort(Protocol):
    """What the driver needs of a `serial.Serial`."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters of the link since the driver started."""

    telemetry: int  # valid TELEMETRY frames
    bad_crc: int
    bad_length: int
    bad_size: int
    skipped_bytes: int
    unknown_frames: int  # valid CRC, type this host does not know
    telemetry_lost: int  # gaps in the board's sequence numbers
    board_resets: int
    last_flags: int | None
    consecutive_bad: int


class SerialMotorDriver(MotorDriver):
    """MotorDriver over a serial link; `port` is a `serial.Serial` or anything like it."""

    def __init__(
        self,
        port: SerialPort,
        *,
        counts_per_wheel_rev: float,
        link_timeout_s: float = 0.2,
        max_bad_frames: int = 10,
        left_inverted: bool = False,
        right_inverted: bool = False,
        name: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._port = port
        self.counts_per_wheel_rev = float(counts_per_wheel_rev)
        self.link_timeout_s = link_timeout_s
        self.max_bad_frames = max_bad_frames
        self._signs = (-1 if left_inverted else 1, -1 if right_inverted else 1)
        self.name = name or str(getattr(port, "port", None) or "serial port")
        self._clock = clock
        self._parser = FrameParser()
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._telemetry_event = threading.Event()
        self._latest: Telemetry | None = None
        self._latest_at = 0.0  # host time the latest telemetry was received
        self._latest_sampled = 0.0  # host time its counts were sampled (via BoardClock)
        self._board_clock = BoardClock()
        #: host monotonic time at which the counts of the last read_encoders() were sampled
        self.sampled_at: float | None = None
        #: how old those counts were when read_encoders() returned them, s: a caller on
        #: another clock (the event loop's) uses `its_now - sample_age_s` as their time
        self.sample_age_s = 0.0
        self._offsets = [0, 0]  # added to the board's counts after board restarts
        self._seen_running = False  # a telemetry without FLAG_BOOT has arrived
        self._telemetry = 0
        self._unknown = 0
        self._lost = 0
        self._resets = 0
        self._consecutive_bad = 0
        self._port_error: str | None = None
        self._closing = threading.Event()
        self._closed = False
        self.write_timeouts = 0  # SET_SPEED writes pyserial reported as timed out
        self._reader = threading.Thread(
            target=self._read_loop, name=f"motor-link {self.name}", daemon=True
        )
        self._reader.start()

    @classmethod
    def from_config(
        cls, cfg: MotorsConfig, serial_port: SerialPort | None = None
    ) -> SerialMotorDriver:
        """The driver for `[motors]`. Opens `motors.serial.port` with pyserial unless a port
        object is given, then waits up to connect_timeout_s for the first telemetry (an
        Arduino resets when its port opens and needs a moment to boot)."""
        link = cfg.serial
        if serial_port is None:
            import serial  # pyserial; imported here so the module loads without it

            if not link.port:
                raise DeviceMissingError("motors.serial.port is not set")
            try:
                serial_port = serial.Serial(
                    link.port, link.baud, timeout=link.timeout_s, write_timeout=link.write_timeout_s
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise DeviceMissingError(f"motor board: cannot open {link.port}: {exc}") from exc
        driver = cls(
            serial_port,
            counts_per_wheel_rev=cfg.left.decoded_counts_per_rev,
            link_timeout_s=link.link_timeout_s,
            max_bad_frames=link.max_bad_frames,
            left_inverted=cfg.left.inverted,
            right_inverted=cfg.right.inverted,
            name=link.port,
        )
        if not driver.wait_for_telemetry(link.connect_timeout_s):
            stats = driver.stats
            driver.close()
            raise DeviceMissingError(
                f"motor board on {driver.name}: no valid telemetry within "
                f"{link.connect_timeout_s} s (bad CRC {stats.bad_crc}, skipped bytes "
                f"{stats.skipped_bytes}; check the port, baud = {link.baud} and the firmware)"
            )
        return driver

    # ------------------------------------------------------------------ reader thread
    def _read_loop(self) -> None:
        while not self._closing.is_set():
            try:
                waiting = self._port.in_waiting
                data = self._port.read(waiting if waiting > 0 else 1)
            except Exception as exc:  # noqa: BLE001 (SerialException, OSError, closed port)
                if not self._closing.is_set():
                    with self._lock:
                        self._port_error = f"{type(exc).__name__}: {exc}"
                    log.error("motor link read failed", port=self.name, error=str(exc))
                return
            if data:
                self._handle(self._parser.feed(data))

    def _handle(self, items: list[Any]) -> None:
        now = self._clock()
        accepted = False
        with self._lock:
            for item in items:
                if isinstance(item, BadFrame):
                    self._consecutive_bad += 1
                elif item.msg_type != MSG_TELEMETRY:
                    self._unknown += 1
                else:
                    self._accept(Telemetry.decode(item.payload), now)
                    accepted = True
        if accepted:
            self._telemetry_event.set()

    def _accept(self, tel: Telemetry, now: float) -> None:
        previous = self._latest
        if previous is not None:
            gap = (tel.seq - previous.seq) & 0xFFFF
            if tel.flags & FLAG_BOOT and self._seen_running:
                # The board restarted: its counts began again at 0; keep ours continuous.
                self._offsets[0] += previous.left_counts
                self._offsets[1] += previous.right_counts
                self._resets += 1
                self._seen_running = False
                self._board_clock.reset()
                log.warning("motor board restarted", port=self.name, resets=self._resets)
            elif gap > 1:
                self._lost += gap - 1
        if not tel.flags & FLAG_BOOT:
            self._seen_running = True
        self._latest = tel
        self._latest_at = now
        self._latest_sampled = self._board_clock.update(tel.board_time_us, now)
        self._telemetry += 1
        self._consecutive_bad = 0

    def wait_for_telemetry(self, timeout_s: float) -> bool:
        """Block until a valid telemetry frame has arrived (True) or timeout_s passed."""
        return self._telemetry_event.wait(timeout_s)

    # ------------------------------------------------------------------ state
    @property
    def stats(self) -> LinkStats:
        p = self._parser
        with self._lock:
            return LinkStats(
                telemetry=self._telemetry,
                bad_crc=p.bad_crc,
                bad_length=p.bad_length,
                bad_size=p.bad_size,
                skipped_bytes=p.skipped_bytes,
                unknown_frames=self._unknown,
                telemetry_lost=self._lost,
                board_resets=self._resets,
                last_flags=None if self._latest is None else self._latest.flags,
                consecutive_bad=self._consecutive_bad,
            )

    @property
    def last_telemetry(self) -> Telemetry | None:
        """The newest valid telemetry as the board sent it (board frame, no inversion)."""
        with self._lock:
            return self._latest

    # ------------------------------------------------------------------ MotorDriver
    def _send(self, frame: bytes) -> None:
        with self._write_lock:
            if self._closed:
                raise DriverError(f"motor board on {self.name}: the driver is closed")
            self._port.write(frame)

    def set_outputs(self, left: float, right: float) -> None:
        if self._closed:
            raise DriverError(f"motor board on {self.name}: set_outputs() after close()")
        duties = (check_duty("left", left), check_duty("right", right))
        frame = encode_set_speed(self._signs[0] * duties[0], self._signs[1] * duties[1])
        try:
            self._send(frame)
        except DriverError:
            raise  # closed meanwhile
        except _serial_timeout() as exc:
            # pyserial 3.5 raises this after a complete write when the writing thread was
            # descheduled past write_timeout; a truly dead link shows up as missing telemetry
            # (read_encoders) and the board's own watchdog stops the motors meanwhile.
            self.write_timeouts += 1
            log.warning("motor_board_write_timeout", port=self.name, error=str(exc),
                        count=self.write_timeouts)
        except Exception as exc:  # noqa: BLE001 (SerialException, OSError)
            raise MotorLinkError(
                f"motor board on {self.name}: sending SET_SPEED failed: {exc}"
            ) from exc

    def ping(self) -> None:
        """Send PING (refreshes the board's watchdog without changing its outputs)."""
        try:
            self._send(encode_ping())
        except DriverError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise MotorLinkError(f"motor board on {self.name}: sending PING failed: {exc}") from exc

    def read_encoders(self) -> EncoderReading:
        now = self._clock()
        with self._lock:
            tel, at, sampled = self._latest, self._latest_at, self._latest_sampled
            bad, port_error = self._consecutive_bad, self._port_error
            offsets = tuple(self._offsets)
        if self._closed:
            raise DriverError(f"motor board on {self.name}: read_encoders() after close()")
        if port_error is not None:
            raise MotorLinkError(
                f"motor board on {self.name}: the serial port failed ({port_error})"
            )
        if bad >= self.max_bad_frames:
            raise MotorLinkError(
                f"motor board on {self.name}: {bad} corrupt frames in a row (max_bad_frames = "
                f"{self.max_bad_frames}); check the baud rate, wiring and grounding"
            )
        if tel is None:
            raise MotorLinkError(f"motor board on {self.name}: no telemetry received yet")
        age = now - at
        if age > self.link_timeout_s:
            raise MotorLinkError(
                f"motor board on {self.name}: no valid telemetry for {age:.3f} s "
                f"(link_timeout_s = {self.link_timeout_s})"
            )
        self.sampled_at = sampled
        self.sample_age_s = max(0.0, now - sampled)
        left = self._signs[0] * (tel.left_counts + offsets[0])
        right = self._signs[1] * (tel.right_counts + offsets[1])
        return EncoderReading(
            left_counts=left,
            right_counts=right,
            left_edge_interval_s=tel.left_interval_us / 1e6 if tel.left_interval_us else None,
            right_edge_interval_s=tel.right_interval_us / 1e6 if tel.right_interval_us else None,
            age_s=self.sample_age_s,
        )

    def stop(self) -> None:
        """Send STOP, best effort: a dead link is logged, never raised. Safe from any thread
        (a frame being written is finished first); after close() it does nothing."""
        with self._write_lock:
            self._send_stop_locked()

    def _send_stop_locked(self) -> None:
        if self._closed:
            return
        try:
            self._port.write(encode_stop())
        except Exception as exc:  # noqa: BLE001
            log.warning("motor STOP not sent", port=self.name, error=str(exc))

    def close(self) -> None:
        """STOP, end the reader thread, close the port."""
        with self._write_lock:
            if self._closed:
                return
            self._send_stop_locked()
            self._closed = True
        self._closing.set()
        cancel = getattr(self._port, "cancel_read", None)
        if callable(cancel):
            try:
                cancel()
            except Exception:  # noqa: BLE001 (best effort: the read times out anyway)
                pass
        self._reader.join(timeout=1.0)
        try:
            self._port.close()
        except Exception as exc:  # noqa: BLE001
            log.warning("closing the motor port failed", port=self.name, error=str(exc))
