"""A simulated motor-controller board on the far side of a pseudo-terminal.

The driver under test opens `board.port_path` with real pyserial; the board holds the pty's
master end and behaves like firmware/motor_board/motor_board.ino: one main loop that parses
the host's bytes with a byte-at-a-time state machine (written separately from the host's
parser, with the standard library's CRC-CCITT, so the two implementations check each
other), drives two DC motor models (tests/fakes/dc_motor.py) integrated in real time,
counts encoder edges and times them in microseconds, sends TELEMETRY at a fixed rate and
runs its own link watchdog: no valid frame for `link_timeout_s` -> both outputs to zero.

Fault injection, all thread-safe:
- `go_silent()` / `resume()`: the cable is cut: nothing is sent, everything received is lost;
- `send_garbage(n)`: n random bytes into the stream now;
- `corrupt_telemetry(n)`: the next n telemetry frames go out with a wrong CRC;
- `drop_tx_bytes(p)`: each byte sent is lost with probability p;
- `reboot()`: the board resets: outputs off, counts back to 0, FLAG_BOOT until a SET_SPEED.
Random choices come from a seeded generator.
"""

from __future__ import annotations

import binascii
import math
import os
import random
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass, field

from tests.fakes.dc_motor import DcMotor, DcMotorParams, boundaries_between

# Protocol constants, restated from docs/serial-motor-protocol.md (not imported from the
# driver, so a change on one side only is caught by the tests).
SYNC0, SYNC1 = 0xAA, 0x55
MAX_PAYLOAD = 64
SET_SPEED, STOP, PING, TELEMETRY = 0x01, 0x02, 0x03, 0x81
FLAG_LINK_WATCHDOG, FLAG_HOST_STOP, FLAG_BOOT, FLAG_RX_ERROR = 0x01, 0x02, 0x04, 0x08
EDGE_STALE_US = 500_000


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)  # CRC-CCITT, poly 0x1021, MSB first


def frame(msg_type: int, payload: bytes) -> bytes:
    body = bytes((msg_type, len(payload))) + payload
    return bytes((SYNC0, SYNC1)) + body + struct.pack("<H", crc16(body))


@dataclass
class BoardWheel:
    counts_per_rev: float
    quadrature: bool
    params: DcMotorParams = field(default_factory=DcMotorParams)
    motor: DcMotor = field(init=False)
    duty_permille: int = 0  # applied
    direction: int = 1  # last nonzero commanded sign (slot counting)
    counts: int = 0
    last_edge_us: int | None = None
    interval_us: int = 0

    def __post_init__(self) -> None:
        self.motor = DcMotor(self.params)

    @property
    def pulses(self) -> float:
        return self.motor.theta / (2.0 * math.pi) * self.counts_per_rev


class SimulatedMotorBoard:
    """Two wheels behind a pty speaking the motor-board protocol; see the module docstring."""

    SUBSTEP_S = 0.00025

    def __init__(
        self,
        *,
        counts_per_rev: float = 20.0,
        quadrature: bool = False,
        params: DcMotorParams | None = None,
        telemetry_hz: float = 100.0,
        link_timeout_s: float = 0.25,
        seed: int = 0,
    ) -> None:
        self.wheels = [
            BoardWheel(counts_per_rev, quadrature, params or DcMotorParams()) for _ in range(2)
        ]
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.link_timeout_s = link_timeout_s
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port_path = os.ttyname(self._slave)
        self._t0 = time.monotonic() - 4294.0  # micros() wraps (2**32 us) ~1 s into each test
        self.clock_error = 50e-6  # +50 ppm
        # firmware state
        self._rx_state = 0
        self._rx_type = 0
        self._rx_len = 0
        self._rx_buf = bytearray()
        self._rx_crc = 0
        self._last_rx: float | None = None  # time of the last valid frame
        self.flags = FLAG_BOOT
        self.seq = 0
        self.rx_errors = 0  # rejected frames (wraps at 16 bits in telemetry)
        self.rx_frames: dict[int, int] = {}
        self.tx_frames = 0
        self.tx_overflow = 0  # bytes lost because nobody read the pty
        self.watchdog_trips = 0
        self.reboots = 0
        # faults
        self._silent = False
        self._corrupt = 0
        self._drop_p = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> SimulatedMotorBoard:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="motor-board", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    # ------------------------------------------------------------------ faults
    def go_silent(self) -> None:
        with self._lock:
            self._silent = True

    def resume(self) -> None:
        with self._lock:
            self._silent = False

    def send_garbage(self, n: int) -> None:
        with self._lock:
            self._write(bytes(self._rng.randrange(256) for _ in range(n)))

    def corrupt_telemetry(self, n: int) -> None:
        with self._lock:
            self._corrupt += n

    def drop_tx_bytes(self, probability: float) -> None:
        with self._lock:
            self._drop_p = probability

    def reboot(self) -> None:
        with self._lock:
            for w in self.wheels:
                w.duty_permille = 0
                w.counts = 0
                w.last_edge_us = None
                w.interval_us = 0
            self.flags = FLAG_BOOT
            self._last_rx = None
            self._rx_state = 0
            self._t0 = time.monotonic()  # micros() restarts
            self.reboots += 1

    # ------------------------------------------------------------------ inspection
    def true_rpm(self, index: int) -> float:
        return self.wheels[index].motor.rpm

    def duty(self, index: int) -> float:
        """The duty the board applies now, [-1, 1]."""
        return self.wheels[index].duty_permille / 1000.0

    def set_load(self, torque: float) -> None:
        for w in self.wheels:
            w.motor.load_torque = torque

    # ------------------------------------------------------------------ main loop
    def _micros(self, t: float) -> int:
        # the board's clock: from its (re)boot, running a little fast like a real crystal
        return int((t - self._t0) * 1e6 * (1.0 + self.clock_error)) & 0xFFFFFFFF

    @staticmethod
    def _since(later_us: int, earlier_us: int) -> int:
        return (later_us - earlier_us) & 0xFFFFFFFF  # unsigned, as in C: survives the wrap

    def _run(self) -> None:
        last = time.monotonic()
        next_tx = last
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([self._master], [], [], 0.001)
                data = os.read(self._master, 4096) if readable else b""
            except (BlockingIOError, InterruptedError):
                data = b""
            except OSError:
                return  # pty gone
            now = time.monotonic()
            with self._lock:
                # Motion up to now happened under the outputs applied so far; what just
                # arrived takes effect from now on.
                self._integrate(last, min(now - last, 0.2))
                last = now
                if data and not self._silent:
                    for byte in data:
                        self._rx_byte(byte, now)
                self._watchdog(now)
                if now >= next_tx:
                    self._send_telemetry(now)
                    next_tx += self.telemetry_period_s
                    if next_tx < now:  # fell behind: skip, do not burst
                        next_tx = now + self.telemetry_period_s

    def _rx_byte(self, byte: int, now: float) -> None:
        # The firmware's state machine: 0 sync0, 1 sync1, 2 type, 3 len, 4 payload, 5/6 crc.
        s = self._rx_state
        if s == 0:
            self._rx_state = 1 if byte == SYNC0 else 0
        elif s == 1:
            self._rx_state = 2 if byte == SYNC1 else (1 if byte == SYNC0 else 0)
        elif s == 2:
            self._rx_type, self._rx_state = byte, 3
        elif s == 3:
            if byte > MAX_PAYLOAD:
                self._reject()
            else:
                self._rx_len, self._rx_buf = byte, bytearray()
                self._rx_state = 4 if byte else 5
        elif s == 4:
            self._rx_buf.append(byte)
            if len(self._rx_buf) == self._rx_len:
                self._rx_state = 5
        elif s == 5:
            self._rx_crc, self._rx_state = byte, 6
        else:
            self._rx_crc |= byte << 8
            self._rx_state = 0
            body = bytes((self._rx_type, self._rx_len)) + bytes(self._rx_buf)
            if self._rx_crc != crc16(body):
                self._reject()
            else:
                self._on_frame(self._rx_type, bytes(self._rx_buf), now)

    def _reject(self) -> None:
        self.rx_errors += 1
        self.flags |= FLAG_RX_ERROR
        self._rx_state = 0

    def _on_frame(self, msg_type: int, payload: bytes, now: float) -> None:
        if msg_type == SET_SPEED and len(payload) == 4:
            left, right = struct.unpack("<hh", payload)
            for w, d in zip(self.wheels, (left, right)):
                w.duty_permille = max(-1000, min(1000, d))
                if d:
                    w.direction = 1 if d > 0 else -1
            self.flags &= ~(FLAG_LINK_WATCHDOG | FLAG_HOST_STOP | FLAG_BOOT)
        elif msg_type == STOP and not payload:
            for w in self.wheels:
                w.duty_permille = 0
            self.flags |= FLAG_HOST_STOP
        elif msg_type == PING and not payload:
            pass
        else:
            self._reject()  # unknown type or wrong size: not a valid frame for the watchdog
            return
        self.rx_frames[msg_type] = self.rx_frames.get(msg_type, 0) + 1
        self._last_rx = now

    def _watchdog(self, now: float) -> None:
        expired = self._last_rx is None or now - self._last_rx > self.link_timeout_s
        if expired and any(w.duty_permille for w in self.wheels):
            for w in self.wheels:
                w.duty_permille = 0
            self.flags |= FLAG_LINK_WATCHDOG
            self.watchdog_trips += 1

    def _integrate(self, start: float, seconds: float) -> None:
        if seconds <= 0:
            return
        n = max(1, round(seconds / self.SUBSTEP_S))
        h = seconds / n
        for k in range(n):
            t_begin = start + k * h
            for w in self.wheels:
                duty = w.duty_permille / 1000.0
                before = w.pulses
                w.motor.step("drive" if duty else "coast", duty, h)
                self._count(w, before, w.pulses, t_begin, h)

    def _count(self, w: BoardWheel, old: float, new: float, t_begin: float, h: float) -> None:
        if new == old:
            return
        direction = 1 if new > old else -1
        for x in boundaries_between(old, new):
            frac = x - math.floor(x)
            if not w.quadrature and frac not in (0.0, 0.5):
                continue  # a slot sensor only sees channel A's edges
            if w.quadrature:
                w.counts += direction
            else:
                w.counts += w.direction
            t_edge = t_begin + (x - old) / (new - old) * h  # ISR time of the edge
            us = self._micros(t_edge)
            if w.last_edge_us is not None:
                w.interval_us = max(1, self._since(us, w.last_edge_us))
            w.last_edge_us = us

    def _send_telemetry(self, now: float) -> None:
        now_us = self._micros(now)
        intervals = []
        for w in self.wheels:
            stale = w.last_edge_us is None or self._since(now_us, w.last_edge_us) > EDGE_STALE_US
            intervals.append(0 if stale else w.interval_us)
        payload = struct.pack(
            "<HBIiiIIhhH",
            self.seq,
            self.flags,
            now_us,
            self.wheels[0].counts,
            self.wheels[1].counts,
            intervals[0],
            intervals[1],
            self.wheels[0].duty_permille,
            self.wheels[1].duty_permille,
            self.rx_errors & 0xFFFF,
        )
        data = bytearray(frame(TELEMETRY, payload))
        if self._corrupt:
            self._corrupt -= 1
            data[-1] ^= 0x5A
        self.seq = (self.seq + 1) & 0xFFFF
        self.flags &= ~FLAG_RX_ERROR
        if not self._silent:
            self._write(bytes(data))
            self.tx_frames += 1

    def _write(self, data: bytes) -> None:
        if self._drop_p:
            data = bytes(b for b in data if self._rng.random() >= self._drop_p)
        try:
            os.write(self._master, data)
        except BlockingIOError:
            self.tx_overflow += len(data)
        except OSError:
            pass
