"""Wire format of the host <-> motor board link (docs/serial-motor-protocol.md).

Frame: `AA 55 | type | len | payload (len bytes) | crc16 (little-endian)`, CRC-16/CCITT-FALSE
(polynomial 0x1021, initial 0xFFFF, no reflection, no final XOR) over type, len and payload.
All multi-byte fields are little-endian. The parser resynchronises after garbage: on a bad
CRC or an impossible length it drops only the first sync byte and scans on, so a real frame
that starts inside the rejected bytes is still found.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

SYNC = b"\xaa\x55"
HEADER_LEN = 4  # sync (2), type, len
CRC_LEN = 2
MAX_PAYLOAD = 64

# host -> board
MSG_SET_SPEED = 0x01  # int16 left, int16 right: duty in permille, -1000..1000
MSG_STOP = 0x02  # empty: both outputs to zero now
MSG_PING = 0x03  # empty: refreshes the board's link watchdog
# board -> host
MSG_TELEMETRY = 0x81  # TELEMETRY_FORMAT, at a fixed rate (100 Hz on the reference board)

# TELEMETRY status flags
FLAG_LINK_WATCHDOG = 0x01  # outputs stopped: no valid frame from the host in time
FLAG_HOST_STOP = 0x02  # outputs stopped by a STOP frame
FLAG_BOOT = 0x04  # no valid SET_SPEED since the board started (counts restarted at 0)
FLAG_RX_ERROR = 0x08  # the board rejected a frame since its previous telemetry
FLAG_FAULT = 0x10  # driver chip fault input asserted (where the board has one)

# seq, flags, board time (us, when the counts were sampled), counts L/R, edge interval us L/R,
# applied duty permille L/R, rx errors
TELEMETRY_FORMAT = "<HBIiiIIhhH"
TELEMETRY_LEN = struct.calcsize(TELEMETRY_FORMAT)
SET_SPEED_FORMAT = "<hh"
SET_SPEED_LEN = struct.calcsize(SET_SPEED_FORMAT)
PERMILLE = 1000

_PAYLOAD_LEN = {
    MSG_SET_SPEED: SET_SPEED_LEN, MSG_STOP: 0, MSG_PING: 0, MSG_TELEMETRY: TELEMETRY_LEN,
}


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE; check value of b"123456789" is 0x29B1."""
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ byte) & 0xFF]
    return crc


def encode_frame(msg_type: int, payload: bytes = b"") -> bytes:
    if not 0 <= msg_type <= 0xFF:
        raise ValueError(f"message type {msg_type} does not fit a byte")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds MAX_PAYLOAD = {MAX_PAYLOAD}")
    body = bytes((msg_type, len(payload))) + payload
    return SYNC + body + struct.pack("<H", crc16_ccitt(body))


def duty_to_permille(duty: float) -> int:
    return max(-PERMILLE, min(PERMILLE, round(duty * PERMILLE)))


def encode_set_speed(left: float, right: float) -> bytes:
    """SET_SPEED for signed duties in [-1, 1]."""
    return encode_frame(
        MSG_SET_SPEED,
        struct.pack(SET_SPEED_FORMAT, duty_to_permille(left), duty_to_permille(right)),
    )


def encode_stop() -> bytes:
    return encode_frame(MSG_STOP)


def encode_ping() -> bytes:
    return encode_frame(MSG_PING)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One TELEMETRY payload. Intervals are microseconds, 0 meaning unknown or stale;
    `board_time_us` is the board's microsecond clock (wraps at 2**32) when it sampled the counts."""

    seq: int
    flags: int
    board_time_us: int
    left_counts: int
    right_counts: int
    left_interval_us: int
    right_interval_us: int
    left_duty_permille: int
    right_duty_permille: int
    rx_errors: int

    def encode(self) -> bytes:
        return encode_frame(
            MSG_TELEMETRY,
            struct.pack(
                TELEMETRY_FORMAT,
                self.seq & 0xFFFF,
                self.flags & 0xFF,
                self.board_time_us & 0xFFFFFFFF,
                self.left_counts,
                self.right_counts,
                self.left_interval_us,
                self.right_interval_us,
                self.left_duty_permille,
                self.right_duty_permille,
                self.rx_errors & 0xFFFF,
            ),
        )

    @classmethod
    def decode(cls, payload: bytes) -> Telemetry:
        if len(payload) != TELEMETRY_LEN:
            raise ValueError(f"TELEMETRY payload is {len(payload)} bytes, expected {TELEMETRY_LEN}")
        return cls(*struct.unpack(TELEMETRY_FORMAT, payload))


@dataclass(frozen=True, slots=True)
class Frame:
    msg_type: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class BadFrame:
    """A rejected frame: reason is "crc", "length" (impossible len) or "size" (wrong len for
    its type)."""

    reason: str
    msg_type: int


class FrameParser:
    """Incremental parser: feed it bytes as they arrive, get frames and rejects in order."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.bad_crc = 0
        self.bad_length = 0
        self.bad_size = 0
        self.skipped_bytes = 0  # bytes discarded while looking for a sync

    @property
    def bad_frames(self) -> int:
        return self.bad_crc + self.bad_length + self.bad_size

    def feed(self, data: bytes) -> list[Frame | BadFrame]:
        self._buf += data
        out: list[Frame | BadFrame] = []
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # keep a trailing 0xAA: it may be the first half of the next sync
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.skipped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.skipped_bytes += start
                del buf[:start]
            if len(buf) < HEADER_LEN:
                break
            msg_type, length = buf[2], buf[3]
            if length > MAX_PAYLOAD:
                self.bad_length += 1
                out.append(BadFrame("length", msg_type))
                del buf[:1]
                continue
            total = HEADER_LEN + length + CRC_LEN
            if len(buf) < total:
                break
            body = bytes(buf[2 : HEADER_LEN + length])
            (crc,) = struct.unpack_from("<H", buf, HEADER_LEN + length)
            if crc != crc16_ccitt(body):
                self.bad_crc += 1
                out.append(BadFrame("crc", msg_type))
                del buf[:1]
                continue
            del buf[:total]
            expected = _PAYLOAD_LEN.get(msg_type)
            if expected is not None and expected != length:
                self.bad_size += 1
                out.append(BadFrame("size", msg_type))
                continue
            self.frames += 1
            out.append(Frame(msg_type, body[2:]))
        return out
