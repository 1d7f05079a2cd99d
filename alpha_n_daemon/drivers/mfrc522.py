"""NXP MFRC522 (RC522 module) reader for MIFARE Classic tags, over the Pi's SPI bus.

Talks the chip's register protocol through a `spidev.SpiDev`-like object and drives the
reset line (NRSTPD) through an `RPi.GPIO`-like module. Neither module is imported here at
module import: `Mfrc522Reader` imports them only when it is built without injected ones, so
the daemon and its tests run on machines without them.

One poll (`poll`) is one ISO/IEC 14443-A activation plus one MIFARE block read:

    WUPA -> ATQA; ANTICOLLISION/SELECT per cascade level (BCC and CRC_A checked) -> SAK;
    MFAuthent (key A) -> Status2Reg.MFCrypto1On; READ -> 16 bytes + CRC_A (checked);
    HLTA (sent encrypted, while Crypto1 is still on) and Crypto1 off.

Why WUPA and HLTA: after a read the tag is ACTIVE, and ISO 14443-3 tells an ACTIVE (or READY)
tag to drop silently back to IDLE on the next REQA: the well-known "every other read fails".
Halting the tag at the end of every poll and waking it with WUPA (which HALT tags answer)
gets an answer on every poll from a tag resting in the field.

Why the chip's timer: every frame's end is detected from ComIrqReg: RxIRq (a reply), IdleIRq
(a command finished) or TimerIRq (the chip's own ~25 ms timer, started automatically at the
end of each transmission by TModeReg.TAuto, ran out: nobody answered). The driver sleeps
between a bounded handful of ComIrqReg reads, starting at the frame's expected air time and
doubling, instead of spinning thousands of SPI reads.

CRC_A is computed by the chip's CalcCRC coprocessor (waiting on DivIrqReg.CRCIRq). The result
of a frame's CRC is a pure function of its bytes, so results are kept in a small cache: a tag
resting in the field costs no CRC round trips after its first read.

SPI cost: counted in `stats` (transactions and bytes clocked); multi-register reads go in one
transaction (the chip returns each addressed register one byte later).
"""

from __future__ import annotations

import importlib
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol

import structlog

from alpha_n_daemon.drivers.base import (
    DeviceMissingError,
    DriverError,
    RfidReader,
    TagRead,
    TransientDriverError,
)

if TYPE_CHECKING:
    from alpha_n_daemon.rfid.config import RfidConfig

__all__ = [
    "Mfrc522Reader",
    "Mfrc522Stats",
    "RfidAuthError",
    "RfidCollisionError",
    "RfidCrcError",
    "RfidNakError",
    "RfidNoTagError",
    "RfidProtocolError",
    "RfidTimeoutError",
    "wait_for_tag",
]

# ----------------------------------------------------------------------------- errors


class RfidCollisionError(TransientDriverError):
    """Two or more tags answered at once and their UIDs differ."""


class RfidCrcError(TransientDriverError):
    """A reply's CRC_A (or a UID's BCC) does not match: a garbled frame."""


class RfidTimeoutError(TransientDriverError):
    """The tag stopped answering in the middle of an exchange (it left the field)."""


class RfidNoTagError(RfidTimeoutError):
    """Nothing answered the wake-up (used by the explicit read/write calls; poll returns None)."""


class RfidNakError(TransientDriverError):
    """The tag refused a command with a 4-bit NAK."""


class RfidAuthError(TransientDriverError):
    """MIFARE authentication failed: wrong key for the sector, or the tag left."""


class RfidProtocolError(TransientDriverError):
    """A reply with the wrong shape (length, bits, flags) or a chip-reported framing error."""


# ----------------------------------------------------------------------------- chip constants

# Registers (datasheet section 9); the SPI address byte is (reg << 1) & 0x7E, | 0x80 to read.
_COMMAND = 0x01
_COM_IRQ = 0x04
_DIV_IRQ = 0x05
_ERROR = 0x06
_STATUS2 = 0x08
_FIFO_DATA = 0x09
_FIFO_LEVEL = 0x0A
_CONTROL = 0x0C
_BIT_FRAMING = 0x0D
_COLL = 0x0E
_MODE = 0x11
_TX_CONTROL = 0x14
_TX_ASK = 0x15
_CRC_RESULT_H = 0x21
_CRC_RESULT_L = 0x22
_RF_CFG = 0x26
_T_MODE = 0x2A
_T_PRESCALER = 0x2B
_T_RELOAD_H = 0x2C
_T_RELOAD_L = 0x2D
_VERSION = 0x37

# CommandReg commands
_CMD_IDLE = 0x00
_CMD_CALC_CRC = 0x03
_CMD_TRANSMIT = 0x04
_CMD_TRANSCEIVE = 0x0C
_CMD_MF_AUTHENT = 0x0E
_CMD_SOFT_RESET = 0x0F
_POWER_DOWN = 0x10

# ComIrqReg / DivIrqReg / ErrorReg / Status2Reg bits
_TX_IRQ = 0x40
_RX_IRQ = 0x20
_IDLE_IRQ = 0x10
_TIMER_IRQ = 0x01
_CRC_IRQ = 0x04
_ERR_BUFFER_OVFL = 0x10
_ERR_COLL = 0x08
_ERR_CRC = 0x04
_ERR_PARITY = 0x02
_ERR_PROTOCOL = 0x01
_MF_CRYPTO1_ON = 0x08

# Initial configuration. Timer: f = 13.56 MHz / (2 * 169 + 1) = 40 kHz (25 us per tick),
# 1000 ticks = 25 ms; TAuto starts it at the end of every transmission.
_T_MODE_VALUE = 0x80
_T_PRESCALER_VALUE = 0xA9
_T_RELOAD_VALUE = 1000
_TIMER_S = (_T_RELOAD_VALUE + 1) * (2 * _T_PRESCALER_VALUE + 1) / 13.56e6
_TX_ASK_VALUE = 0x40  # Force100ASK: MIFARE cards need 100% ASK modulation
_MODE_VALUE = 0x3D  # TxWaitRF, PolMFin high, CRC preset 01 = 0x6363 (CRC_A)
_TX_CONTROL_OFF = 0x80  # reset value: Tx1RFEn/Tx2RFEn clear
_TX_CONTROL_ON = 0x83
_RF_CFG_RESERVED = 0x08  # RFCfgReg's reserved bits keep their reset value
_RX_GAIN_BITS = {18: 0b000, 23: 0b001, 33: 0b100, 38: 0b101, 43: 0b110, 48: 0b111}

# ISO 14443-3 and MIFARE Classic commands
_WUPA = 0x52
_SEL = (0x93, 0x95, 0x97)
_CASCADE_TAG = 0x88
_SAK_CASCADE = 0x04
_SAK_MIFARE_CLASSIC = 0x08
_HLTA = (0x50, 0x00)
_MF_AUTH_KEY_A = 0x60
_MF_READ = 0x30
_MF_WRITE = 0xA0
_MF_ACK = 0x0A

_ETU_S = 128 / 13.56e6  # one bit at 106 kbit/s
_CARD_FDT_S = 100e-6
_BLOCKS_1K = 64

# Waiting for the chip: sleep, read, double the sleep; at most this many reads per frame.
_MAX_IRQ_READS = 10
_MAX_SLEEP_S = 8e-3
_SOFT_RESET_READS = 10
_HARD_RESET_LOW_S = 1e-3
_OSCILLATOR_START_S = 50e-3
_CRC_CACHE_SIZE = 64

# VersionReg values. Genuine NXP chips read 0x91 (v1.0) or 0x92 (v2.0); the rest are clones
# and counterfeits seen on cheap RC522 boards (they mostly work; log it once).
_GENUINE_VERSIONS = {0x91: "MFRC522 v1.0", 0x92: "MFRC522 v2.0"}
_CLONE_VERSIONS = {
    0x88: "FM17522 (Fudan clone)",
    0x89: "FM17522E (Fudan clone)",
    0xB2: "FM17522 (Fudan clone, 0xB2)",
    0x12: "counterfeit MFRC522 (0x12)",
    0x90: "MFRC522 v0.0 (pre-production)",
}

_log = structlog.get_logger(__name__)


class SpiDevLike(Protocol):
    """The part of `spidev.SpiDev` the driver uses."""

    max_speed_hz: int
    mode: int

    def open(self, bus: int, device: int) -> None: ...
    def xfer2(self, values: list[int]) -> list[int]: ...
    def close(self) -> None: ...


@dataclass
class Mfrc522Stats:
    """Counters since construction. `spi_bytes` counts bytes clocked (each transaction moves
    as many bytes in as out)."""

    spi_transactions: int = 0
    spi_bytes: int = 0
    polls: int = 0
    tag_reads: int = 0
    empty_polls: int = 0
    foreign_tags: int = 0
    crc_computed: int = 0
    crc_cached: int = 0
    errors: dict[str, int] = field(default_factory=dict)

    def snapshot(self) -> Mfrc522Stats:
        return replace(self, errors=dict(self.errors))


@dataclass(frozen=True, slots=True)
class _Reply:
    data: bytes
    last_bits: int  # valid bits in the last byte, 0 = all 8
    error: int  # ErrorReg at the end of the frame


@dataclass(frozen=True, slots=True)
class _Selected:
    uid: bytes
    sak: int


def _bcc(data: bytes) -> int:
    value = 0
    for byte in data:
        value ^= byte
    return value


def _airtime_s(n_bytes: int) -> float:
    return (n_bytes * 9 + 2) * _ETU_S


def _check_writable_block(block: int) -> None:
    if isinstance(block, bool) or not isinstance(block, int):
        raise ValueError(f"block must be an int, got {block!r}")
    if not 0 <= block < _BLOCKS_1K:
        raise ValueError(f"block {block} is outside a MIFARE Classic 1K (0..{_BLOCKS_1K - 1})")
    if block == 0:
        raise ValueError("refusing to write block 0: it is the manufacturer block (UID)")
    if block % 4 == 3:
        raise ValueError(
            f"refusing to write block {block}: it is the trailer of sector {block // 4} "
            "(keys and access bits; a bad write locks the sector for good)"
        )


class Mfrc522Reader(RfidReader):
    """An MFRC522 on `/dev/spidev{bus}.{device}`; see the module docstring for the protocol.

    `spi`: an unopened `spidev.SpiDev`-like object (None: import spidev and make one).
    `gpio`: an `RPi.GPIO`-like module for the reset line on BCM pin `reset_pin` (None with a
    pin: import RPi.GPIO; `reset_pin=None`: NRSTPD is tied high, no GPIO used).
    `sleep` is injectable so tests run on a virtual clock.

    The constructor resets and configures the chip: DeviceMissingError when nothing answers.
    """

    def __init__(
        self,
        spi: SpiDevLike | None = None,
        gpio: Any = None,
        *,
        bus: int = 0,
        device: int = 0,
        speed_hz: int = 1_000_000,
        reset_pin: int | None = 25,
        key_a: bytes = b"\xff" * 6,
        data_block: int = 4,
        rx_gain_db: int = 48,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if len(key_a) != 6:
            raise ValueError(f"key_a must be 6 bytes, got {len(key_a)}")
        if rx_gain_db not in _RX_GAIN_BITS:
            raise ValueError(f"rx_gain_db {rx_gain_db} is not one of {sorted(_RX_GAIN_BITS)}")
        if not 0 <= data_block < _BLOCKS_1K or data_block == 0 or data_block % 4 == 3:
            raise ValueError(f"data_block {data_block} is block 0, a trailer or out of range")
        if not 0 < speed_hz <= 10_000_000:
            raise ValueError(f"speed_hz {speed_hz} outside the MFRC522's 1..10 MHz SPI range")
        self.bus, self.device = bus, device
        self.key_a = bytes(key_a)
        self.data_block = data_block
        self.stats = Mfrc522Stats()
        self.chip_version: str = "unknown"
        self._sleep = sleep
        self._reset_pin = reset_pin
        self._crc_cache: OrderedDict[bytes, bytes] = OrderedDict()
        self._crypto_on = False  # an MFAuthent was attempted: end with HLTA + Crypto1 off
        self._closed = False
        self._log = _log.bind(device=f"spidev{bus}.{device}")
        if spi is None:
            spi = _import("spidev", "SPI (spidev)").SpiDev()
        if gpio is None and reset_pin is not None:
            gpio = _import("RPi.GPIO", "the reset pin (RPi.GPIO)")
        self._spi = spi
        self._gpio = gpio if reset_pin is not None else None
        try:
            spi.open(bus, device)
        except OSError as exc:
            raise DeviceMissingError(
                f"cannot open /dev/spidev{bus}.{device} for the MFRC522: {exc} (is SPI enabled "
                "with dtparam=spi=on, and is the device visible to this service?)"
            ) from exc
        try:
            spi.max_speed_hz = speed_hz
            spi.mode = 0
            self._init_chip(rx_gain_db)
        except BaseException:
            self._release()
            raise

    @classmethod
    def from_config(
        cls,
        cfg: RfidConfig,
        spi_module: Any = None,
        gpio_module: Any = None,
        *,
        sleep: Callable[[float], None] = time.sleep,
    ) -> Mfrc522Reader:
        """Build from `[rfid]`; `spi_module`/`gpio_module` stand in for spidev / RPi.GPIO."""
        spi = (spi_module or _import("spidev", "SPI (spidev)")).SpiDev()
        gpio = gpio_module
        if gpio is None and cfg.reset_pin is not None:
            gpio = _import("RPi.GPIO", "the reset pin (RPi.GPIO)")
        return cls(
            spi,
            gpio,
            bus=cfg.spi_bus,
            device=cfg.spi_device,
            speed_hz=cfg.speed_hz,
            reset_pin=cfg.reset_pin,
            key_a=cfg.key_a_bytes,
            data_block=cfg.data_block,
            rx_gain_db=cfg.rx_gain_db,
            sleep=sleep,
        )

    # ------------------------------------------------------------------ public API

    def poll(self) -> TagRead | None:
        """One poll: TagRead(uid, block) for an Alpha-N-readable tag, TagRead(uid, None) for
        a tag whose data block cannot be read with our key (a foreign tag), None when nothing
        answers. Transient errors raise (see the Rfid*Error classes)."""
        self.stats.polls += 1
        try:
            result = self._poll_once()
        except TransientDriverError as exc:
            self._count_error(exc)
            raise
        if result is None:
            self.stats.empty_polls += 1
        elif result.block is None:
            self.stats.foreign_tags += 1
        else:
            self.stats.tag_reads += 1
        return result

    def read_block(self, block: int | None = None) -> TagRead:
        """Read `block` (default: the data block) of the tag in the field, for provisioning.
        RfidNoTagError when no tag answers, RfidAuthError when the key is wrong."""
        block = self.data_block if block is None else block
        if isinstance(block, bool) or not isinstance(block, int) or not 0 <= block < _BLOCKS_1K:
            raise ValueError(f"block {block!r} is outside a MIFARE Classic 1K (0..63)")
        selected = self._require_tag()
        try:
            self._require_classic(selected)
            self._authenticate(block, selected.uid)
            return TagRead(selected.uid, self._mifare_read(block))
        finally:
            self._end_session()

    def write_block(self, block: int, data: bytes, *, verify: bool = True) -> bytes:
        """Write 16 bytes to `block` of the tag in the field and (by default) read them back.
        Returns the tag's UID. Refuses block 0 and sector trailers (ValueError, before any
        radio traffic)."""
        _check_writable_block(block)
        data = bytes(data)
        if len(data) != 16:
            raise ValueError(f"a MIFARE Classic block holds 16 bytes, got {len(data)}")
        selected = self._require_tag()
        try:
            self._require_classic(selected)
            self._authenticate(block, selected.uid)
            self._mifare_write(block, data)
            if verify:
                back = self._mifare_read(block)
                if back != data:
                    raise RfidProtocolError(
                        f"block {block} reads back {back.hex()} after writing {data.hex()}"
                    )
            return selected.uid
        finally:
            self._end_session()

    def close(self) -> None:
        """Antenna off, release SPI and the reset pin. Safe to call twice."""
        if self._closed:
            return
        try:
            self._write(_TX_CONTROL, _TX_CONTROL_OFF)
        except Exception as exc:  # best effort: the bus may already be gone
            self._log.warning("rfid_antenna_off_failed", error=str(exc))
        self._release()

    # ------------------------------------------------------------------ poll internals

    def _poll_once(self) -> TagRead | None:
        selected = self._activate()
        if selected is None:
            return None
        try:
            if not self._is_readable_classic(selected):
                return TagRead(selected.uid, None)
            try:
                self._authenticate(self.data_block, selected.uid)
            except RfidAuthError:
                # Wrong key and "tag left mid-auth" look the same to the chip (no answer to
                # the token). A tag that left will not answer a fresh wake-up; a foreign tag
                # will, and is reported as such instead of as an error.
                self._write(_STATUS2, 0x00)  # a plain WUPA needs Crypto1 off
                again = self._activate()
                if again is not None and again.uid == selected.uid:
                    return TagRead(selected.uid, None)
                raise
            return TagRead(selected.uid, self._mifare_read(self.data_block))
        finally:
            self._end_session()

    def _is_readable_classic(self, selected: _Selected) -> bool:
        if not selected.sak & _SAK_MIFARE_CLASSIC:
            return False
        if selected.sak & 0x01 and self.data_block >= 20:  # MIFARE Mini: 5 sectors
            return False
        return True

    def _require_tag(self) -> _Selected:
        selected = self._activate()
        if selected is None:
            raise RfidNoTagError("no tag answers in the reader's field")
        return selected

    def _require_classic(self, selected: _Selected) -> None:
        if not selected.sak & _SAK_MIFARE_CLASSIC:
            raise RfidProtocolError(
                f"tag {selected.uid.hex()} (SAK 0x{selected.sak:02x}) is not a MIFARE Classic"
            )

    def _activate(self) -> _Selected | None:
        """WUPA + anticollision/select over up to three cascade levels. None: no answer."""
        atqa = self._transceive(bytes([_WUPA]), tx_last_bits=7, expect_bytes=2)
        if atqa is None:
            return None
        try:
            return self._select(atqa)
        except TransientDriverError:
            # Tags that answered WUPA sit in READY; one left there would treat the next
            # WUPA as an error and stay silent (a lost poll). HLTA puts them to sleep.
            self._end_session()
            raise

    def _select(self, atqa: _Reply) -> _Selected:
        # A collision inside ATQA is normal (tags of different UID sizes); only the UID
        # anticollision below decides whether two tags are in the field.
        if atqa.error & ~_ERR_COLL or len(atqa.data) != 2 or atqa.last_bits:
            raise RfidProtocolError(
                f"bad ATQA {atqa.data.hex()} ({atqa.last_bits} bits, ErrorReg 0x{atqa.error:02x})"
            )
        uid = b""
        for level, sel in enumerate(_SEL, start=1):
            reply = self._transceive(bytes([sel, 0x20]), expect_bytes=5)
            if reply is None:
                raise RfidTimeoutError(f"tag answered WUPA but not anticollision level {level}")
            if reply.error & _ERR_COLL:
                position = self._read(_COLL) & 0x1F or 32
                raise RfidCollisionError(
                    f"two or more tags in the field: their UIDs differ at bit {position} of "
                    f"cascade level {level}"
                )
            self._check_frame(reply, 5, f"anticollision level {level}")
            if _bcc(reply.data[:4]) != reply.data[4]:
                raise RfidCrcError(
                    f"UID part {reply.data[:4].hex()} has BCC 0x{reply.data[4]:02x}, expected "
                    f"0x{_bcc(reply.data[:4]):02x}"
                )
            frame = bytes([sel, 0x70]) + reply.data
            sak_reply = self._transceive(frame + self._crc(frame), expect_bytes=3)
            if sak_reply is None:
                raise RfidTimeoutError(f"tag did not answer SELECT at cascade level {level}")
            self._check_frame(sak_reply, 3, f"SELECT level {level}")
            self._check_crc(sak_reply.data, f"SAK at level {level}")
            sak = sak_reply.data[0]
            if sak & _SAK_CASCADE:
                if reply.data[0] != _CASCADE_TAG:
                    raise RfidProtocolError(
                        f"SAK 0x{sak:02x} says the UID continues but level {level} has no "
                        "cascade tag"
                    )
                uid += reply.data[1:4]
                continue
            return _Selected(uid + reply.data[:4], sak)
        raise RfidProtocolError("SAK still says 'UID not complete' after cascade level 3")

    def _authenticate(self, block: int, uid: bytes) -> None:
        """MFAuthent with key A; Crypto1 is on afterwards or RfidAuthError is raised."""
        self._crypto_on = True  # from here on, end the session with HLTA + Crypto1 off
        frame = bytes([_MF_AUTH_KEY_A, block]) + self.key_a + uid[-4:]
        self._start(frame, _CMD_MF_AUTHENT)
        done = self._wait(_IDLE_IRQ, expected_s=2e-3, extra=(_ERROR, _STATUS2))
        if done is None:
            raise RfidAuthError(
                f"authentication to block {block} of tag {uid.hex()} failed: wrong key A for "
                f"sector {block // 4}, or the tag left the field"
            )
        _irq, error, status2 = done
        if error & (_ERR_PROTOCOL | _ERR_BUFFER_OVFL | _ERR_PARITY):
            raise RfidProtocolError(f"MFAuthent ended with ErrorReg 0x{error:02x}")
        if not status2 & _MF_CRYPTO1_ON:
            raise RfidAuthError(
                f"authentication to block {block} of tag {uid.hex()} finished without "
                "Crypto1 (Status2Reg.MFCrypto1On clear)"
            )

    def _mifare_read(self, block: int) -> bytes:
        frame = bytes([_MF_READ, block])
        reply = self._transceive(frame + self._crc(frame), expect_bytes=18)
        if reply is None:
            raise RfidTimeoutError(f"tag stopped answering while reading block {block}")
        self._raise_if_nak(reply, f"READ block {block}")
        self._check_frame(reply, 18, f"READ block {block}")
        self._check_crc(reply.data, f"READ block {block}")
        return reply.data[:16]

    def _mifare_write(self, block: int, data: bytes) -> None:
        frame = bytes([_MF_WRITE, block])
        for phase, payload, expected in (
            ("command", frame + self._crc(frame), 0.5e-3),
            ("data", data + self._crc(data), 5e-3),  # the tag writes its EEPROM first
        ):
            reply = self._transceive(payload, expect_bytes=1, expected_s=expected)
            if reply is None:
                raise RfidTimeoutError(f"tag stopped answering WRITE block {block} ({phase})")
            self._raise_if_nak(reply, f"WRITE block {block} ({phase})")
            if reply.last_bits != 4 or len(reply.data) != 1:
                raise RfidProtocolError(
                    f"WRITE block {block} ({phase}): expected a 4-bit ACK, got "
                    f"{reply.data.hex()} ({reply.last_bits} bits)"
                )

    def _end_session(self) -> None:
        """HLTA (encrypted if a Crypto1 session is on, so the tag understands it) then
        Crypto1 off. Best effort: the tag may be gone, which is fine."""
        try:
            frame = bytes(_HLTA)
            self._start(frame + self._crc(frame), _CMD_TRANSMIT)
            self._wait(_IDLE_IRQ, expected_s=_airtime_s(4))
        except TransientDriverError as exc:
            self._log.debug("rfid_halt_failed", error=str(exc))
        finally:
            if self._crypto_on:
                self._write(_STATUS2, 0x00)  # MFCrypto1On can only be cleared by software
                self._crypto_on = False

    def _raise_if_nak(self, reply: _Reply, what: str) -> None:
        if reply.last_bits == 4 and len(reply.data) == 1 and reply.data[0] & 0x0F != _MF_ACK:
            code = reply.data[0] & 0x0F
            meaning = "CRC or parity error" if code in (0x1, 0x5) else "operation not allowed"
            raise RfidNakError(f"tag NAKed {what}: 0x{code:x} ({meaning})")

    def _check_frame(self, reply: _Reply, length: int, what: str) -> None:
        if reply.error & (_ERR_PROTOCOL | _ERR_PARITY | _ERR_BUFFER_OVFL):
            raise RfidProtocolError(f"{what}: chip reported ErrorReg 0x{reply.error:02x}")
        if reply.error & _ERR_COLL:
            raise RfidCollisionError(f"{what}: collision (two tags answering)")
        if len(reply.data) != length or reply.last_bits:
            raise RfidProtocolError(
                f"{what}: expected {length} bytes, got {len(reply.data)} "
                f"({reply.data.hex()}, {reply.last_bits or 8} bits in the last byte)"
            )

    def _check_crc(self, data: bytes, what: str) -> None:
        # CRC_A over data + its CRC leaves residue 0 (no final xor)
        residue = self._crc(data)
        if residue != b"\x00\x00":
            raise RfidCrcError(
                f"{what}: CRC_A mismatch over {data.hex()} (residue {residue.hex()})"
            )

    # ------------------------------------------------------------------ chip primitives

    def _transceive(
        self,
        data: bytes,
        *,
        tx_last_bits: int = 0,
        expect_bytes: int,
        expected_s: float | None = None,
    ) -> _Reply | None:
        """Send a frame and receive the reply: None when the chip's timer ran out first."""
        if expected_s is None:
            expected_s = _airtime_s(len(data)) + _CARD_FDT_S + _airtime_s(expect_bytes)
        self._start(data, _CMD_TRANSCEIVE, framing=tx_last_bits)
        done = self._wait(_RX_IRQ, expected_s=expected_s, extra=(_ERROR, _FIFO_LEVEL, _CONTROL))
        if done is None:
            return None
        _irq, error, level, control = done
        n = level & 0x7F
        payload = bytes(self._read_many([_FIFO_DATA] * n)) if n else b""
        return _Reply(payload, control & 0x07, error)

    def _start(self, data: bytes, command: int, framing: int = 0) -> None:
        """Load the FIFO and start `command` (Transceive also needs StartSend)."""
        self._write(_COMMAND, _CMD_IDLE)  # stop whatever runs (CalcCRC would eat the FIFO)
        self._write(_COM_IRQ, 0x7F)  # Set1 = 0: clear all interrupt flags
        self._write(_FIFO_LEVEL, 0x80)  # FlushBuffer
        self._write_many(_FIFO_DATA, data)
        if command == _CMD_TRANSCEIVE:
            # StartSend must be 0 when the command starts (a stale 1 could start sending at
            # once); then set it, with TxLastBits for short frames.
            self._write(_BIT_FRAMING, framing & 0x07)
            self._write(_COMMAND, command)
            self._write(_BIT_FRAMING, 0x80 | (framing & 0x07))
        else:
            self._write(_COMMAND, command)

    def _wait(
        self, done_mask: int, *, expected_s: float, extra: Sequence[int] = ()
    ) -> tuple[int, ...] | None:
        """Sleep-and-read ComIrqReg (with `extra` registers in the same transaction) until
        `done_mask` is set -> the values; until TimerIRq -> None. Bounded: if neither shows
        within _MAX_IRQ_READS reads / the timer period plus margin, the chip is misbehaving."""
        delay = max(expected_s, 100e-6)
        waited = 0.0
        regs = [_COM_IRQ, *extra]
        for _ in range(_MAX_IRQ_READS):
            self._sleep(delay)
            waited += delay
            values = self._read_many(regs)
            irq = values[0]
            if irq & 0x80:  # bit 7 (Set1) always reads 0: 1 means MISO is stuck high
                raise self._missing(f"ComIrqReg read 0x{irq:02x}")
            if irq & done_mask:
                return tuple(values)
            if irq & _TIMER_IRQ:
                return None
            if waited > _TIMER_S + 10e-3:
                break
            delay = min(delay * 2, _MAX_SLEEP_S)
        version = self._read(_VERSION)
        if version in (0x00, 0xFF):
            raise self._missing(f"VersionReg read 0x{version:02x} mid-operation")
        raise RfidTimeoutError(
            f"MFRC522 set neither the completion flag nor its timer flag within "
            f"{waited * 1e3:.1f} ms (ComIrqReg 0x{irq:02x})"
        )

    def _crc(self, data: bytes) -> bytes:
        """CRC_A of `data`, low byte first, from the chip's CalcCRC coprocessor (cached)."""
        cached = self._crc_cache.get(data)
        if cached is not None:
            self._crc_cache.move_to_end(data)
            self.stats.crc_cached += 1
            return cached
        self._write(_COMMAND, _CMD_IDLE)
        self._write(_DIV_IRQ, _CRC_IRQ)  # Set2 = 0: clear CRCIRq
        self._write(_FIFO_LEVEL, 0x80)
        self._write_many(_FIFO_DATA, data)
        self._write(_COMMAND, _CMD_CALC_CRC)
        delay = 50e-6
        for _ in range(5):  # a few us per byte: normally done on the first read
            div, low, high = self._read_many([_DIV_IRQ, _CRC_RESULT_L, _CRC_RESULT_H])
            if div & _CRC_IRQ:
                break
            self._sleep(delay)
            delay *= 4
        else:
            raise RfidTimeoutError("the MFRC522's CRC coprocessor did not finish")
        result = bytes([low, high])
        self.stats.crc_computed += 1
        self._crc_cache[data] = result
        if len(self._crc_cache) > _CRC_CACHE_SIZE:
            self._crc_cache.popitem(last=False)
        return result

    # ------------------------------------------------------------------ init / SPI

    def _init_chip(self, rx_gain_db: int) -> None:
        if self._gpio is not None and self._reset_pin is not None:
            gpio = self._gpio
            gpio.setmode(gpio.BCM)
            gpio.setup(self._reset_pin, gpio.OUT, initial=gpio.HIGH)
            gpio.output(self._reset_pin, gpio.LOW)  # hard reset: NRSTPD low
            self._sleep(_HARD_RESET_LOW_S)
            gpio.output(self._reset_pin, gpio.HIGH)
            self._sleep(_OSCILLATOR_START_S)
        version = self._read(_VERSION)
        if version in (0x00, 0xFF):
            raise self._missing(f"VersionReg read 0x{version:02x}")
        self._identify(version)
        self._write(_COMMAND, _CMD_SOFT_RESET)
        for _ in range(_SOFT_RESET_READS):
            self._sleep(1e-3)
            if not self._read(_COMMAND) & _POWER_DOWN:
                break
        else:
            raise DeviceMissingError(
                f"MFRC522 on SPI bus {self.bus} device {self.device} did not finish its soft "
                "reset (CommandReg.PowerDown stayed set)"
            )
        reload = _T_RELOAD_VALUE
        gain = (_RX_GAIN_BITS[rx_gain_db] << 4) | _RF_CFG_RESERVED
        settings = [
            (_T_MODE, _T_MODE_VALUE),
            (_T_PRESCALER, _T_PRESCALER_VALUE),
            (_T_RELOAD_H, reload >> 8),
            (_T_RELOAD_L, reload & 0xFF),
            (_TX_ASK, _TX_ASK_VALUE),
            (_MODE, _MODE_VALUE),
            (_RF_CFG, gain),
            (_TX_CONTROL, _TX_CONTROL_ON),
        ]
        for reg, value in settings:
            self._write(reg, value)
        readback = self._read_many([reg for reg, _ in settings])
        wrong = [
            f"0x{reg:02x}=0x{got:02x} (wrote 0x{value:02x})"
            for (reg, value), got in zip(settings, readback, strict=True)
            if got != value
        ]
        if wrong:
            raise DriverError(
                f"MFRC522 on SPI bus {self.bus} device {self.device} did not keep its "
                f"configuration: {', '.join(wrong)} (check the MOSI wire)"
            )
        self._log.info("rfid_reader_ready", chip=self.chip_version, gain_db=rx_gain_db,
                       timer_ms=round(_TIMER_S * 1e3, 2))

    def _identify(self, version: int) -> None:
        if version in _GENUINE_VERSIONS:
            self.chip_version = _GENUINE_VERSIONS[version]
        elif version in _CLONE_VERSIONS:
            self.chip_version = _CLONE_VERSIONS[version]
            self._log.warning(
                "rfid_reader_clone", version=f"0x{version:02x}", chip=self.chip_version,
                note="not a genuine NXP MFRC522; usually works, range may be shorter",
            )
        else:
            self.chip_version = f"unknown (VersionReg 0x{version:02x})"
            self._log.warning(
                "rfid_reader_unknown_version", version=f"0x{version:02x}",
                note="not a known MFRC522 or clone; continuing",
            )

    def _missing(self, detail: str) -> DeviceMissingError:
        pin = f"BCM {self._reset_pin}" if self._reset_pin is not None else "tied high"
        return DeviceMissingError(
            f"no MFRC522 answers on SPI bus {self.bus} device {self.device} ({detail}): check "
            f"the wiring, the 3.3 V supply, the reset line ({pin}) and that SPI is enabled"
        )

    def _xfer(self, values: list[int]) -> list[int]:
        self.stats.spi_transactions += 1
        self.stats.spi_bytes += len(values)
        try:
            return self._spi.xfer2(values)
        except OSError as exc:
            raise DeviceMissingError(
                f"SPI transfer to /dev/spidev{self.bus}.{self.device} failed: {exc}"
            ) from exc

    def _read(self, reg: int) -> int:
        return self._read_many([reg])[0]

    def _read_many(self, regs: Sequence[int]) -> list[int]:
        """Several registers in one transaction (the FIFO register may repeat: burst read)."""
        addresses = [0x80 | ((reg << 1) & 0x7E) for reg in regs]
        return self._xfer([*addresses, 0x00])[1:]

    def _write(self, reg: int, value: int) -> None:
        self._xfer([(reg << 1) & 0x7E, value & 0xFF])

    def _write_many(self, reg: int, values: bytes) -> None:
        if values:
            self._xfer([(reg << 1) & 0x7E, *values])

    def _count_error(self, exc: Exception) -> None:
        name = type(exc).__name__
        self.stats.errors[name] = self.stats.errors.get(name, 0) + 1

    def _release(self) -> None:
        self._closed = True
        try:
            self._spi.close()
        finally:
            if self._gpio is not None and self._reset_pin is not None:
                try:
                    self._gpio.cleanup(self._reset_pin)
                except Exception as exc:  # noqa: BLE001 (best effort at shutdown)
                    self._log.warning("rfid_gpio_cleanup_failed", error=str(exc))


def _import(name: str, what: str) -> Any:
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise DeviceMissingError(
            f"the MFRC522 driver needs {what}, which is not installed here (install the "
            f"'pi' extra on the Raspberry Pi): {exc}"
        ) from exc


def wait_for_tag(
    reader: RfidReader,
    timeout_s: float,
    *,
    period_s: float = 0.05,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> TagRead | None:
    """Poll until a tag answers or `timeout_s` passes (provisioning CLI helper). Transient
    errors (a tag sliding in, two tags) are logged and polled through; None on timeout."""
    deadline = clock() + timeout_s
    while True:
        try:
            result = reader.poll()
        except TransientDriverError as exc:
            _log.info("rfid_wait_retry", error=str(exc), kind=type(exc).__name__)
            result = None
        if result is not None:
            return result
        if clock() >= deadline:
            return None
        sleep(period_s)
