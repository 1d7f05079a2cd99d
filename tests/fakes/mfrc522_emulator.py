"""A register-level NXP MFRC522 emulator behind a fake `spidev.SpiDev`, plus MIFARE Classic
cards in its RF field and a fake `RPi.GPIO` for the reset (NRSTPD) line.

Behavioural, not a call counter (DESIGN.md: gpiozero's mock pins are the standard): the
driver under test talks SPI bytes, and everything it can observe comes from the same state a
real chip would have.

Modelled (register addresses and bits from the MFRC522 datasheet, written independently of
the driver so that an address typo in one is caught by the other):

* SPI framing: address byte ``(reg << 1) & 0x7E`` (| 0x80 to read); a read transaction sends
  a sequence of read addresses terminated by 0x00 and gets each value one byte later; a write
  transaction is one address byte followed by data bytes, all written to that register (FIFO
  bursts). Malformed address bytes raise `SpiProtocolViolation`.
* FIFO (64 bytes, FIFOLevelReg, FlushBuffer, BufferOvfl), CommandReg commands Idle, Mem,
  GenerateRandomID, CalcCRC, Transmit, Receive, Transceive, MFAuthent, SoftReset (PowerDown
  bit reads 1 while the chip wakes up), ComIrqReg/DivIrqReg Set1/Set2 semantics, ErrorReg
  (CollErr, CRCErr, ProtocolErr, BufferOvfl), CollReg, Status2Reg MFCrypto1On, BitFramingReg
  StartSend/TxLastBits/RxAlign, ControlReg RxLastBits, TxModeReg/RxModeReg CRC enables.
* The timer: with TModeReg.TAuto it starts at the end of each transmission and, unless a
  reply starts first, sets TimerIRq after ``(TReload + 1) * (2 * TPrescaler + 1) / 13.56 MHz``.
  Without TAuto nothing ever ends a frame that gets no reply: a driver that relies on the
  timer must set it up.
* The CRC coprocessor computes CRC_A per ISO/IEC 14443-3 from the preset ModeReg selects
  (0x0000, 0x6363, 0xA671, 0xFFFF); the reset value of ModeReg selects 0xFFFF, so a driver
  that forgets to set 0x6363 sends frames the cards reject.
* Air timing: 106 kbit/s, 9 bits per byte (parity) plus SOF/EOF, card frame delay ~90 us.
  Time is virtual (`VirtualClock`); every SPI transaction costs a little of it, and events
  (TxIRq, RxIRq, TimerIRq, CRCIRq) become visible only once the clock has passed them.
* Cards need the antenna on (TxControlReg) and 100% ASK (TxASKReg.Force100ASK); a card whose
  `min_rx_gain_db` exceeds RFCfgReg's receiver gain is not heard.

Cards (`MifareClassicCard`): 4-, 7- or 10-byte UID, 64 blocks, per-sector keys A/B in the
trailers, ISO 14443-3 states IDLE / READY / ACTIVE / HALT (with the "*" variants: a card woken
from HALT falls back to HALT), bit-oriented anticollision, SELECT with CRC_A and BCC, MIFARE
authentication, READ / two-phase WRITE with 4-bit ACK/NAK, HLTA. A card in READY or ACTIVE
that receives REQA or WUPA falls back to IDLE (or HALT) *without answering*: the classic
"every other read fails" trap. Crypto1 is not simulated bit-exactly; what matters is modelled:
an authenticated card only understands frames sent with MFCrypto1On set, and a card without
a session does not understand encrypted frames.

Not modelled: parity errors from noise, the IRQ pin, the UART/I2C host interfaces, the
self-test, analog settings beyond the receiver gain.
"""

from __future__ import annotations

import enum
import heapq
import itertools
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

# ----------------------------------------------------------------------------- registers

COMMAND_REG = 0x01
COM_IEN_REG = 0x02
DIV_IEN_REG = 0x03
COM_IRQ_REG = 0x04
DIV_IRQ_REG = 0x05
ERROR_REG = 0x06
STATUS1_REG = 0x07
STATUS2_REG = 0x08
FIFO_DATA_REG = 0x09
FIFO_LEVEL_REG = 0x0A
WATER_LEVEL_REG = 0x0B
CONTROL_REG = 0x0C
BIT_FRAMING_REG = 0x0D
COLL_REG = 0x0E
MODE_REG = 0x11
TX_MODE_REG = 0x12
RX_MODE_REG = 0x13
TX_CONTROL_REG = 0x14
TX_ASK_REG = 0x15
CRC_RESULT_REG_H = 0x21
CRC_RESULT_REG_L = 0x22
RF_CFG_REG = 0x26
T_MODE_REG = 0x2A
T_PRESCALER_REG = 0x2B
T_RELOAD_REG_H = 0x2C
T_RELOAD_REG_L = 0x2D
T_COUNTER_VAL_REG_H = 0x2E
T_COUNTER_VAL_REG_L = 0x2F
VERSION_REG = 0x37

# CommandReg commands
CMD_IDLE = 0x0
CMD_MEM = 0x1
CMD_GENERATE_RANDOM_ID = 0x2
CMD_CALC_CRC = 0x3
CMD_TRANSMIT = 0x4
CMD_NO_CMD_CHANGE = 0x7
CMD_RECEIVE = 0x8
CMD_TRANSCEIVE = 0xC
CMD_MF_AUTHENT = 0xE
CMD_SOFT_RESET = 0xF

# ComIrqReg bits
TX_IRQ = 0x40
RX_IRQ = 0x20
IDLE_IRQ = 0x10
HI_ALERT_IRQ = 0x08
LO_ALERT_IRQ = 0x04
ERR_IRQ = 0x02
TIMER_IRQ = 0x01
# DivIrqReg bits
CRC_IRQ = 0x04
# ErrorReg bits
WR_ERR = 0x80
TEMP_ERR = 0x40
BUFFER_OVFL = 0x10
COLL_ERR = 0x08
CRC_ERR = 0x04
PARITY_ERR = 0x02
PROTOCOL_ERR = 0x01
# Status2Reg
MF_CRYPTO1_ON = 0x08

#: Reset values (datasheet register overview); unlisted registers reset to 0x00.
RESET_VALUES: dict[int, int] = {
    COMMAND_REG: 0x20,
    COM_IEN_REG: 0x80,
    COM_IRQ_REG: 0x14,
    STATUS1_REG: 0x21,
    WATER_LEVEL_REG: 0x08,
    CONTROL_REG: 0x10,
    COLL_REG: 0xA0,
    MODE_REG: 0x3F,
    TX_CONTROL_REG: 0x80,
    0x16: 0x10,  # TxSelReg
    0x17: 0x84,  # RxSelReg
    0x18: 0x84,  # RxThresholdReg
    0x19: 0x4D,  # DemodReg
    0x1C: 0x62,  # MfTxReg
    0x1F: 0xEB,  # SerialSpeedReg
    CRC_RESULT_REG_H: 0xFF,
    CRC_RESULT_REG_L: 0xFF,
    0x24: 0x26,  # ModWidthReg
    RF_CFG_REG: 0x48,
    0x27: 0x88,  # GsNReg
    0x28: 0x20,  # CWGsPReg
    0x29: 0x20,  # ModGsPReg
}

CRC_PRESETS = (0x0000, 0x6363, 0xA671, 0xFFFF)
RX_GAIN_DB = (18, 23, 18, 23, 33, 38, 43, 48)  # RFCfgReg bits 6-4

FC_HZ = 13.56e6
ETU_S = 128 / FC_HZ  # one bit at 106 kbit/s
CARD_FDT_S = 90e-6  # frame delay time, PICC reply after the reader's frame
SOFT_RESET_S = 0.5e-3
HARD_RESET_STARTUP_S = 5e-3
FIFO_SIZE = 64

# ISO 14443-3 / MIFARE Classic frames
REQA = 0x26
WUPA = 0x52
SEL_CODES = (0x93, 0x95, 0x97)
CASCADE_TAG = 0x88
HLTA = 0x50
MF_AUTH_KEY_A = 0x60
MF_AUTH_KEY_B = 0x61
MF_READ = 0x30
MF_WRITE = 0xA0
MF_ACK = 0xA
MF_NAK_INVALID = 0x4
MF_NAK_CRC = 0x1


class SpiProtocolViolation(AssertionError):
    """The driver sent bytes a real MFRC522 would misinterpret (a driver bug)."""


def crc_a(data: bytes | Iterable[int], preset: int = 0x6363) -> int:
    """ISO/IEC 14443-3 CRC_A (reflected x^16 + x^12 + x^5 + 1), bit by bit; transmitted low
    byte first. `preset` is what ModeReg selects (0x6363 for CRC_A)."""
    crc = preset
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


def crc_a_bytes(data: bytes, preset: int = 0x6363) -> bytes:
    return crc_a(data, preset).to_bytes(2, "little")


def bytes_to_bits(data: bytes, last_bits: int = 0) -> list[int]:
    """LSB-first bit list; the last byte contributes `last_bits` bits (0 = all 8)."""
    bits: list[int] = []
    for i, byte in enumerate(data):
        count = last_bits if (i == len(data) - 1 and last_bits) else 8
        bits.extend((byte >> k) & 1 for k in range(count))
    return bits


def bits_to_bytes(bits: list[int], align: int = 0) -> tuple[bytes, int]:
    """Pack LSB-first bits, the first one at bit `align` of byte 0. Returns (bytes, number of
    valid bits in the last byte, 0 meaning all 8): the chip's RxAlign/RxLastBits."""
    out: list[int] = []
    pos, cur = align, 0
    for bit in bits:
        cur |= bit << pos
        pos += 1
        if pos == 8:
            out.append(cur)
            pos, cur = 0, 0
    if pos:
        out.append(cur)
    return bytes(out), pos


def airtime_s(n_bits: int) -> float:
    """Duration of a frame of `n_bits` data bits: a parity bit per byte plus SOF and EOF."""
    return (n_bits + n_bits // 8 + 2) * ETU_S


class VirtualClock:
    """Virtual seconds shared by the fake SPI bus, the emulator and the driver's sleep."""

    def __init__(self, start: float = 0.0) -> None:
        self.now = start
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError(f"negative sleep {seconds}")
        self.sleeps.append(seconds)
        self.now += seconds

    def advance(self, seconds: float) -> None:
        self.now += seconds


# ----------------------------------------------------------------------------- cards


class CardState(enum.Enum):
    IDLE = "idle"
    READY = "ready"
    ACTIVE = "active"
    AUTHENTICATED = "authenticated"  # ACTIVE with a Crypto1 session on one sector
    HALT = "halt"


@dataclass(frozen=True)
class CardReply:
    bits: tuple[int, ...]
    delay_s: float = CARD_FDT_S


def _reply(data: bytes, last_bits: int = 0, delay_s: float = CARD_FDT_S) -> CardReply:
    return CardReply(tuple(bytes_to_bits(data, last_bits)), delay_s)


def _with_crc(data: bytes) -> bytes:
    return data + crc_a_bytes(data)


def _crc_ok(frame: bytes) -> bool:
    return len(frame) >= 3 and crc_a(frame) == 0  # residue of data + CRC_A is 0


DEFAULT_KEY = bytes.fromhex("FFFFFFFFFFFF")
TRANSPORT_ACCESS = bytes.fromhex("FF078069")  # access bits + GPB of a factory-fresh card


class MifareClassicCard:
    """A MIFARE Classic 1K (S50) card: 16 sectors x 4 blocks of 16 bytes.

    `keys_a`/`keys_b` set the sector trailers (default factory key FF..FF everywhere).
    `read_only_blocks`: blocks whose WRITE is NAKed (block 0 always is). `min_rx_gain_db`: the
    receiver gain the reader needs to hear this card (a far or badly coupled card).
    """

    def __init__(
        self,
        uid: bytes,
        *,
        sak: int = 0x08,
        keys_a: dict[int, bytes] | None = None,
        keys_b: dict[int, bytes] | None = None,
        blocks: dict[int, bytes] | None = None,
        read_only_blocks: Iterable[int] = (),
        min_rx_gain_db: int = 18,
        write_delay_s: float = 4e-3,
    ) -> None:
        if len(uid) not in (4, 7, 10):
            raise ValueError(f"UID must have 4, 7 or 10 bytes, got {len(uid)}")
        if len(uid) == 4 and uid[0] == CASCADE_TAG:
            raise ValueError("a 4-byte UID must not start with the cascade tag 0x88")
        self.uid = bytes(uid)
        self.sak = sak
        self.min_rx_gain_db = min_rx_gain_db
        self.write_delay_s = write_delay_s
        self.blocks = [bytearray(16) for _ in range(64)]
        self.read_only_blocks = {0, *read_only_blocks}
        bcc = 0
        for b in self.uid[:4]:
            bcc ^= b
        atqa = self.atqa
        manufacturer = self.uid[:4] + bytes([bcc, sak, atqa[0], atqa[1]]) if len(uid) == 4 \
            else self.uid + bytes([sak, atqa[0], atqa[1]])
        self.blocks[0][: len(manufacturer)] = manufacturer
        keys_a = keys_a or {}
        keys_b = keys_b or {}
        for sector in range(16):
            trailer = (keys_a.get(sector, DEFAULT_KEY) + TRANSPORT_ACCESS
                       + keys_b.get(sector, DEFAULT_KEY))
            self.blocks[sector * 4 + 3][:] = trailer
        for number, data in (blocks or {}).items():
            self.set_block(number, data)
        self.state = CardState.IDLE
        self.from_halt = False  # the ISO "*" states: errors drop back to HALT, not IDLE
        self.cascade_level = 0
        self.auth_sector: int | None = None
        self.pending_write: int | None = None
        self.log: list[str] = []  # what the card did, for tests

    # -- test helpers
    @property
    def atqa(self) -> bytes:
        size_bits = {4: 0b00, 7: 0b01, 10: 0b10}[len(self.uid)]
        return bytes([0x04 | (size_bits << 6), 0x00])

    def set_block(self, number: int, data: bytes) -> None:
        if len(data) != 16:
            raise ValueError("a block has 16 bytes")
        self.blocks[number][:] = data

    def block(self, number: int) -> bytes:
        return bytes(self.blocks[number])

    def key(self, sector: int, key_type: int) -> bytes:
        trailer = self.blocks[sector * 4 + 3]
        return bytes(trailer[0:6] if key_type == MF_AUTH_KEY_A else trailer[10:16])

    def cascade_bytes(self, level: int) -> bytes:
        """The 4 UID bytes (CT-prefixed where the UID continues) + BCC of cascade `level`."""
        uid = self.uid
        if len(uid) == 4:
            parts = [uid]
        elif len(uid) == 7:
            parts = [bytes([CASCADE_TAG]) + uid[:3], uid[3:7]]
        else:
            parts = [bytes([CASCADE_TAG]) + uid[:3], bytes([CASCADE_TAG]) + uid[3:6], uid[6:10]]
        part = parts[level]
        bcc = part[0] ^ part[1] ^ part[2] ^ part[3]
        return part + bytes([bcc])

    @property
    def cascade_levels(self) -> int:
        return {4: 1, 7: 2, 10: 3}[len(self.uid)]

    # -- power
    def power_off(self) -> None:
        self.state = CardState.IDLE  # no field: power-off, which becomes IDLE on power-up
        self.from_halt = False
        self.auth_sector = None
        self.pending_write = None

    def _fall_back(self, why: str) -> None:
        self.log.append(f"fall back ({why}) from {self.state.value}")
        self.state = CardState.HALT if self.from_halt else CardState.IDLE
        self.auth_sector = None
        self.pending_write = None

    # -- frames
    def receive(self, bits: list[int], encrypted: bool) -> CardReply | None:
        """One frame from the reader; returns the reply, or None when the card stays silent."""
        if self.state is CardState.AUTHENTICATED:
            if not encrypted:  # plaintext to an encrypted session decrypts to garbage
                self._fall_back("plain frame during a Crypto1 session")
                return None
            return self._authenticated(bits)
        if encrypted:  # a card without a session cannot understand an encrypted frame
            if self.state in (CardState.READY, CardState.ACTIVE):
                self._fall_back("encrypted frame without a session")
            return None
        if len(bits) == 7:
            return self._short_frame(bits_to_bytes(bits)[0][0])
        if self.state in (CardState.IDLE, CardState.HALT):
            return None
        if self.state is CardState.READY:
            return self._anticollision(bits)
        return self._active(bits)

    def _short_frame(self, command: int) -> CardReply | None:
        if command not in (REQA, WUPA):
            if self.state in (CardState.READY, CardState.ACTIVE):
                self._fall_back(f"short frame 0x{command:02x}")
            return None
        if self.state is CardState.IDLE or (self.state is CardState.HALT and command == WUPA):
            self.from_halt = self.state is CardState.HALT
            self.state = CardState.READY
            self.cascade_level = 0
            self.log.append("REQA" if command == REQA else "WUPA")
            return _reply(self.atqa)
        if self.state in (CardState.READY, CardState.ACTIVE):
            # ISO 14443-3: REQA/WUPA are not valid in READY/ACTIVE: back to IDLE, silently.
            self._fall_back("REQA/WUPA while selected")
        return None

    def _anticollision(self, bits: list[int]) -> CardReply | None:
        if len(bits) < 16:
            self._fall_back("short frame in READY")
            return None
        header = bits_to_bytes(bits[:16])[0]
        sel, nvb = header[0], header[1]
        if sel != SEL_CODES[self.cascade_level]:
            self._fall_back(f"unexpected command 0x{sel:02x} in READY")
            return None
        n_bytes, n_bits = nvb >> 4, nvb & 0x0F
        if not 2 <= n_bytes <= 7 or n_bits > 7:
            self._fall_back(f"bad NVB 0x{nvb:02x}")
            return None
        known = (n_bytes - 2) * 8 + n_bits
        level_bytes = self.cascade_bytes(self.cascade_level)
        if nvb == 0x70:  # SELECT: all 40 bits + CRC_A
            frame, _ = bits_to_bytes(bits)
            if len(bits) != 72 or not _crc_ok(frame):
                self._fall_back("SELECT with bad length or CRC")
                return None
            if frame[2:7] != level_bytes:
                return None  # another card is being selected: stay READY
            if self.cascade_level + 1 < self.cascade_levels:
                self.cascade_level += 1
                self.log.append(f"SELECT cascade level {self.cascade_level}")
                return _reply(_with_crc(bytes([0x04])))
            self.state = CardState.ACTIVE
            self.log.append("SELECT")
            return _reply(_with_crc(bytes([self.sak])))
        if len(bits) != 16 + known or known >= 40:
            self._fall_back("ANTICOLLISION with bad length")
            return None
        level_bits = bytes_to_bits(level_bytes)
        if bits[16:] != level_bits[:known]:
            return None  # not this card's UID prefix: stay READY, silent
        return CardReply(tuple(level_bits[known:]))

    def _active(self, bits: list[int]) -> CardReply | None:
        frame, last = bits_to_bytes(bits)
        if last or not _crc_ok(frame):
            self._fall_back("bad frame in ACTIVE")
            return None
        if frame[:2] == bytes([HLTA, 0x00]) and len(frame) == 4:
            self.state = CardState.HALT
            self.log.append("HALT")
            return None
        if frame[0] in (MF_READ, MF_WRITE):
            self._fall_back("READ/WRITE before authentication")
            return _reply(bytes([MF_NAK_INVALID]), 4)
        self._fall_back(f"unknown command 0x{frame[0]:02x}")
        return None

    def _authenticated(self, bits: list[int]) -> CardReply | None:
        frame, last = bits_to_bytes(bits)
        if last:
            self._fall_back("partial frame in session")
            return None
        if self.pending_write is not None:  # WRITE phase 2: 16 data bytes + CRC_A
            number, self.pending_write = self.pending_write, None
            if len(frame) != 18 or not _crc_ok(frame):
                self._fall_back("WRITE data with bad length or CRC")
                return _reply(bytes([MF_NAK_CRC]), 4)
            self.blocks[number][:] = frame[:16]
            self.log.append(f"WRITE {number}")
            return _reply(bytes([MF_ACK]), 4, delay_s=self.write_delay_s)
        if not _crc_ok(frame):
            self._fall_back("bad CRC in session")
            return _reply(bytes([MF_NAK_CRC]), 4)
        command = frame[0]
        if command == HLTA and len(frame) == 4 and frame[1] == 0:
            self.state = CardState.HALT
            self.auth_sector = None
            self.log.append("HALT (encrypted)")
            return None
        if command in (MF_READ, MF_WRITE) and len(frame) == 4:
            number = frame[1]
            if number >= 64 or number // 4 != self.auth_sector:
                self._fall_back(f"block {number} outside the authenticated sector")
                return _reply(bytes([MF_NAK_INVALID]), 4)
            if command == MF_READ:
                self.log.append(f"READ {number}")
                return _reply(_with_crc(self.block(number)))
            if number in self.read_only_blocks:
                self._fall_back(f"WRITE to read-only block {number}")
                return _reply(bytes([MF_NAK_INVALID]), 4)
            self.pending_write = number
            return _reply(bytes([MF_ACK]), 4)
        self._fall_back(f"unsupported command 0x{command:02x} in session")
        return _reply(bytes([MF_NAK_INVALID]), 4)

    def authenticate(self, key_type: int, number: int, key: bytes, uid4: bytes) -> bool | None:
        """The outcome of the reader's MFAuthent exchange. None: the card did not take part
        (not selected); False: it answered with its nonce but rejected the reader's token
        (wrong key or UID); True: session established on the block's sector."""
        if self.state not in (CardState.ACTIVE, CardState.AUTHENTICATED):
            return None
        if key_type not in (MF_AUTH_KEY_A, MF_AUTH_KEY_B) or number >= 64:
            self._fall_back("bad AUTH command")
            return None
        sector = number // 4
        if key != self.key(sector, key_type) or uid4 != self.uid[-4:]:
            self.log.append(f"AUTH sector {sector} failed")
            self._fall_back("authentication failed")
            return False
        self.state = CardState.AUTHENTICATED
        self.auth_sector = sector
        self.pending_write = None
        self.log.append(f"AUTH sector {sector}")
        return True


# ----------------------------------------------------------------------------- the chip


@dataclass
class AirFrame:
    """One exchange over the air, for tests: what the reader sent and who answered."""

    time: float
    command: str
    data: bytes
    tx_last_bits: int
    encrypted: bool
    replies: int


@dataclass(order=True)
class _Event:
    time: float
    seq: int
    op: int = field(compare=False)
    action: Callable[[], None] = field(compare=False)


class Mfrc522Emulator:
    """The chip. `version` is what VersionReg reads (0x91/0x92 genuine, 0x88 etc. clones,
    0x00 for a dead chip). Cards are put in or out of the field with `add_card`/`remove_card`;
    `remove_after_frames(card, n)` takes a card out after it has received `n` more frames."""

    def __init__(
        self,
        version: int = 0x92,
        *,
        cards: Iterable[MifareClassicCard] = (),
        clock: VirtualClock | None = None,
    ) -> None:
        self.version = version
        self.clock = clock or VirtualClock()
        self.cards: list[MifareClassicCard] = []
        self.regs = [0] * 64
        self.fifo: deque[int] = deque()
        self.powered = True  # NRSTPD high
        self.awake_at = 0.0  # reads of CommandReg show PowerDown until then
        self.air_log: list[AirFrame] = []
        self.command_log: list[tuple[float, int]] = []
        self.reg_writes: list[tuple[float, int, int]] = []
        self.reg_reads: dict[int, int] = {}
        self._events: list[_Event] = []
        self._seq = itertools.count()
        self._op = 0
        self._crc = 0
        self._rx_last_bits = 0
        self._timer_deadline: float | None = None
        self._removals: dict[int, int] = {}  # id(card) -> frames left
        self._corrupt_min_bits: int | None = None
        self._reset_registers()
        for card in cards:
            self.add_card(card)

    # -- test hooks
    def add_card(self, card: MifareClassicCard) -> None:
        card.power_off()
        self.cards.append(card)

    def remove_card(self, card: MifareClassicCard) -> None:
        self.cards.remove(card)
        card.power_off()

    def remove_after_frames(self, card: MifareClassicCard, frames: int) -> None:
        self._removals[id(card)] = frames

    def corrupt_next_reply(self, min_bits: int = 16) -> None:
        """Flip one data bit (bit 9: the second byte) of the next card reply of at least
        `min_bits` bits, parity still right (noise the parity check misses): only a CRC or
        BCC check can catch it."""
        self._corrupt_min_bits = min_bits

    def peek(self, reg: int) -> int:
        """A register's value without side effects (no FIFO pop, not counted)."""
        self._run_due_events()
        return self._read_value(reg, pop=False)

    @property
    def crypto1_on(self) -> bool:
        return bool(self.regs[STATUS2_REG] & MF_CRYPTO1_ON)

    @property
    def antenna_on(self) -> bool:
        return bool(self.regs[TX_CONTROL_REG] & 0x03)

    @property
    def crc_preset(self) -> int:
        return CRC_PRESETS[self.regs[MODE_REG] & 0x03]

    @property
    def rx_gain_db(self) -> int:
        return RX_GAIN_DB[(self.regs[RF_CFG_REG] >> 4) & 0x07]

    @property
    def timer_period_s(self) -> float:
        prescaler = ((self.regs[T_MODE_REG] & 0x0F) << 8) | self.regs[T_PRESCALER_REG]
        reload = (self.regs[T_RELOAD_REG_H] << 8) | self.regs[T_RELOAD_REG_L]
        return (reload + 1) * (2 * prescaler + 1) / FC_HZ

    # -- reset line (wired through FakeGpio)
    def set_reset_line(self, level: int) -> None:
        if not level and self.powered:
            self.powered = False  # hard power-down: oscillator off, field off
            for card in self.cards:
                card.power_off()
            self._cancel_operation()
        elif level and not self.powered:
            self.powered = True
            self._reset_registers()
            self._hard_waking = True
            self.awake_at = self.clock.now + HARD_RESET_STARTUP_S

    # -- SPI
    def transfer(self, data: list[int]) -> list[int]:
        """One SPI transaction (chip select low for the whole list)."""
        self._run_due_events()
        if not data:
            return []
        if not self.powered or (self._hard_waking and self.clock.now < self.awake_at):
            return [0] * len(data)  # powered down, or the oscillator is still starting
        first = data[0]
        for byte in data:
            if not 0 <= byte <= 0xFF:
                raise SpiProtocolViolation(f"SPI byte {byte!r} out of range")
        if first & 0x01:
            raise SpiProtocolViolation(f"address byte 0x{first:02x} has the reserved LSB set")
        if first & 0x80:  # read: every byte but the last is a read address
            out = [0]
            for byte in data[:-1]:
                if not byte & 0x80 or byte & 0x01:
                    raise SpiProtocolViolation(
                        f"byte 0x{byte:02x} inside a read transaction is not a read address"
                    )
                reg = (byte >> 1) & 0x3F
                self.reg_reads[reg] = self.reg_reads.get(reg, 0) + 1
                out.append(self._read_value(reg, pop=True))
            if data[-1] != 0x00:
                raise SpiProtocolViolation(
                    f"read transaction must end with 0x00, got 0x{data[-1]:02x}"
                )
            return out
        reg = (first >> 1) & 0x3F
        if len(data) < 2:
            raise SpiProtocolViolation(f"write to register 0x{reg:02x} without data")
        for value in data[1:]:
            self._write(reg, value)
        return [0] * len(data)

    # -- register access
    def _reset_registers(self) -> None:
        self._cancel_operation()
        self.regs = [0] * 64
        for reg, value in RESET_VALUES.items():
            self.regs[reg] = value
        self.fifo.clear()
        self._rx_last_bits = 0
        self._timer_deadline = None
        self._hard_waking = False
        for card in self.cards:  # TxControlReg resets with the antenna off
            card.power_off()

    def _read_value(self, reg: int, *, pop: bool) -> int:
        now = self.clock.now
        if reg == FIFO_DATA_REG:
            if not self.fifo:
                return 0x00
            return self.fifo.popleft() if pop else self.fifo[0]
        if reg == FIFO_LEVEL_REG:
            return len(self.fifo) & 0x7F
        if reg == COMMAND_REG:
            value = self.regs[COMMAND_REG]
            if now < self.awake_at:
                value |= 0x10  # PowerDown reads 1 while the chip wakes up
            return value
        if reg in (COM_IRQ_REG, DIV_IRQ_REG):
            return self.regs[reg] & 0x7F  # Set1/Set2 are write-only
        if reg == CONTROL_REG:
            return (self.regs[CONTROL_REG] & 0x30) | self._rx_last_bits
        if reg == VERSION_REG:
            return self.version
        if reg == STATUS1_REG:
            running = self._timer_deadline is not None and now < self._timer_deadline
            return (self.regs[STATUS1_REG] & ~0x08 & 0xFF) | (0x08 if running else 0)
        return self.regs[reg]

    def _write(self, reg: int, value: int) -> None:
        self.reg_writes.append((self.clock.now, reg, value))
        if reg == COMMAND_REG:
            self.regs[COMMAND_REG] = (self.regs[COMMAND_REG] & 0x0F) | (value & 0x30)
            command = value & 0x0F
            if command != CMD_NO_CMD_CHANGE:
                self._start_command(command)
        elif reg in (COM_IRQ_REG, DIV_IRQ_REG):
            if value & 0x80:
                self.regs[reg] |= value & 0x7F
            else:
                self.regs[reg] &= ~value & 0x7F
        elif reg == FIFO_DATA_REG:
            if len(self.fifo) >= FIFO_SIZE:
                self.regs[ERROR_REG] |= BUFFER_OVFL
            elif self._command == CMD_CALC_CRC:
                self._crc = crc_a([value], self._crc)  # CalcCRC consumes bytes as they come
                self._finish_crc()
            else:
                self.fifo.append(value)
        elif reg == FIFO_LEVEL_REG:
            if value & 0x80:
                self.fifo.clear()
                self.regs[ERROR_REG] &= ~BUFFER_OVFL & 0xFF
        elif reg == BIT_FRAMING_REG:
            self.regs[BIT_FRAMING_REG] = value
            if value & 0x80 and self._command == CMD_TRANSCEIVE:
                self._transmit(CMD_TRANSCEIVE)
        elif reg == CONTROL_REG:
            self.regs[CONTROL_REG] = (self.regs[CONTROL_REG] & 0x0F) | (value & 0x30)
            if value & 0x40:  # TStartNow
                self._start_timer(self.clock.now)
            if value & 0x80:  # TStopNow
                self._timer_deadline = None
        elif reg == COLL_REG:
            self.regs[COLL_REG] = (self.regs[COLL_REG] & 0x7F) | (value & 0x80)
        elif reg == STATUS2_REG:
            # MFCrypto1On can only be cleared by software (MFAuthent sets it)
            keep = self.regs[STATUS2_REG] & MF_CRYPTO1_ON & value
            self.regs[STATUS2_REG] = (value & 0xC0) | keep | (self.regs[STATUS2_REG] & 0x07)
        elif reg == TX_CONTROL_REG:
            was_on = self.antenna_on
            self.regs[TX_CONTROL_REG] = value
            if was_on and not self.antenna_on:
                for card in self.cards:
                    card.power_off()
        elif reg in (ERROR_REG, STATUS1_REG, VERSION_REG, T_COUNTER_VAL_REG_H,
                     T_COUNTER_VAL_REG_L, CRC_RESULT_REG_H, CRC_RESULT_REG_L):
            pass  # read-only
        else:
            self.regs[reg] = value

    @property
    def _command(self) -> int:
        return self.regs[COMMAND_REG] & 0x0F

    def _set_command(self, command: int) -> None:
        self.regs[COMMAND_REG] = (self.regs[COMMAND_REG] & 0x30) | command

    # -- commands
    def _cancel_operation(self) -> None:
        self._op += 1  # pending events of the previous command are dropped
        self._timer_deadline = None

    def _start_command(self, command: int) -> None:
        self.command_log.append((self.clock.now, command))
        self._cancel_operation()
        if command == CMD_SOFT_RESET:
            self._reset_registers()
            self.awake_at = self.clock.now + SOFT_RESET_S
            return
        self._set_command(command)
        if command == CMD_IDLE:
            return
        if command == CMD_CALC_CRC:
            self.regs[DIV_IRQ_REG] &= ~CRC_IRQ & 0x7F
            self._crc = self.crc_preset
            while self.fifo:
                self._crc = crc_a([self.fifo.popleft()], self._crc)
            self._finish_crc()
        elif command == CMD_TRANSMIT:
            self._transmit(CMD_TRANSMIT)
        elif command == CMD_MF_AUTHENT:
            self._mf_authent()
        elif command in (CMD_MEM, CMD_GENERATE_RANDOM_ID):
            self._set_command(CMD_IDLE)
            self.regs[COM_IRQ_REG] |= IDLE_IRQ
        # Transceive waits for StartSend; Receive waits for a frame that never comes unasked.

    def _finish_crc(self) -> None:
        self.regs[CRC_RESULT_REG_H] = self._crc >> 8
        self.regs[CRC_RESULT_REG_L] = self._crc & 0xFF
        self.regs[DIV_IRQ_REG] |= CRC_IRQ

    def _schedule(self, when: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._events, _Event(when, next(self._seq), self._op, action))

    def _run_due_events(self) -> None:
        while self._events and self._events[0].time <= self.clock.now:
            event = heapq.heappop(self._events)
            if event.op == self._op:
                event.action()

    def _start_timer(self, start: float) -> None:
        deadline = start + self.timer_period_s
        self._timer_deadline = deadline

        def expire() -> None:
            if self._timer_deadline == deadline:
                self._timer_deadline = None
                self.regs[COM_IRQ_REG] |= TIMER_IRQ

        self._schedule(deadline, expire)

    def _cards_hearing(self) -> list[MifareClassicCard]:
        """Cards that can decode the reader's frames right now."""
        if not (self.powered and self.antenna_on and self.regs[TX_ASK_REG] & 0x40):
            return []
        return list(self.cards)

    def _deliver(self, bits: list[int], command: str, data: bytes, tx_last: int,
                 ) -> list[tuple[MifareClassicCard, CardReply]]:
        encrypted = self.crypto1_on
        replies: list[tuple[MifareClassicCard, CardReply]] = []
        for card in self._cards_hearing():
            reply = card.receive(list(bits), encrypted)
            if reply is not None and card.min_rx_gain_db <= self.rx_gain_db:
                replies.append((card, reply))
        self.air_log.append(AirFrame(self.clock.now, command, data, tx_last, encrypted,
                                     len(replies)))
        self._count_frame()
        return replies

    def _count_frame(self) -> None:
        for card in list(self.cards):
            left = self._removals.get(id(card))
            if left is None:
                continue
            if left <= 1:
                del self._removals[id(card)]
                self.remove_card(card)
            else:
                self._removals[id(card)] = left - 1

    def _transmit(self, command: int) -> None:
        """Send the FIFO (Transceive after StartSend, or Transmit)."""
        self.regs[ERROR_REG] &= TEMP_ERR  # error flags are cleared when a transmission starts
        self.regs[COLL_REG] |= 0x20  # CollPosNotValid until a collision is seen
        data = bytes(self.fifo)
        self.fifo.clear()
        framing = self.regs[BIT_FRAMING_REG]
        tx_last, rx_align = framing & 0x07, (framing >> 4) & 0x07
        if self.regs[TX_MODE_REG] & 0x80 and data:  # TxCRCEn
            data = data + crc_a_bytes(data, self.crc_preset)
            tx_last = 0
        bits = bytes_to_bits(data, tx_last)
        now = self.clock.now
        tx_end = now + airtime_s(len(bits))
        name = "Transmit" if command == CMD_TRANSMIT else "Transceive"
        replies = self._deliver(bits, name, data, tx_last)

        def tx_done() -> None:
            self.regs[COM_IRQ_REG] |= TX_IRQ
            if command == CMD_TRANSMIT:
                self._set_command(CMD_IDLE)
                self.regs[COM_IRQ_REG] |= IDLE_IRQ

        self._schedule(tx_end, tx_done)
        if command == CMD_TRANSMIT:
            return
        self._receive_after(tx_end, replies, rx_align)

    def _receive_after(self, tx_end: float,
                       replies: list[tuple[MifareClassicCard, CardReply]],
                       rx_align: int) -> None:
        timer_on = bool(self.regs[T_MODE_REG] & 0x80)
        receiver_off = bool(self.regs[COMMAND_REG] & 0x20)
        if replies and not receiver_off:
            rx_start = tx_end + min(r.delay_s for _, r in replies)
            timer_deadline = tx_end + self.timer_period_s
            if timer_on and rx_start > timer_deadline:
                self._start_timer(tx_end)  # expires first; the late reply still lands
            bits, collision = self._combine([r.bits for _, r in replies])
            if self._corrupt_min_bits is not None and len(bits) >= self._corrupt_min_bits:
                self._corrupt_min_bits = None
                bits[9] ^= 1  # second byte, parity "right": only the CRC can tell
            rx_end = rx_start + airtime_s(len(bits))
            self._schedule(rx_end, lambda: self._land(bits, collision, rx_align))
        elif timer_on:
            self._start_timer(tx_end)

    def _combine(self, replies: list[tuple[int, ...]]) -> tuple[list[int], int | None]:
        """What the receiver demodulates when several cards answer at once: bits they agree
        on, and the index of the first bit where they differ (Manchester collision)."""
        length = max(len(r) for r in replies)
        out: list[int] = []
        collision: int | None = None
        for i in range(length):
            values = {r[i] for r in replies if i < len(r)}
            if len(values) == 1:
                out.append(values.pop())
            else:
                if collision is None:
                    collision = i
                out.append(1)
        if collision is not None and not self.regs[COLL_REG] & 0x80:  # ValuesAfterColl = 0
            out = out[: collision + 1] + [0] * (length - collision - 1)
        return out, collision

    def _land(self, bits: list[int], collision: int | None, rx_align: int) -> None:
        data, last_bits = bits_to_bytes(bits, rx_align)
        errors = 0
        if self.regs[RX_MODE_REG] & 0x80 and not last_bits:  # RxCRCEn: check and strip
            if crc_a(data, self.crc_preset) != 0:
                errors |= CRC_ERR
            data = data[:-2]
        for byte in data:
            if len(self.fifo) >= FIFO_SIZE:
                errors |= BUFFER_OVFL
                break
            self.fifo.append(byte)
        self._rx_last_bits = last_bits
        if collision is not None:
            errors |= COLL_ERR
            position = rx_align + collision + 1
            self.regs[COLL_REG] = (self.regs[COLL_REG] & 0x80) | (
                (position & 0x1F) if position <= 32 else 0x20
            )
        self.regs[ERROR_REG] |= errors
        self.regs[COM_IRQ_REG] |= RX_IRQ | (ERR_IRQ if errors else 0)
        self._timer_deadline = None  # the timer stopped at the first received bit

    def _mf_authent(self) -> None:
        data = bytes(self.fifo)
        self.fifo.clear()
        self.regs[ERROR_REG] &= TEMP_ERR
        now = self.clock.now
        if len(data) != 12:
            self.regs[ERROR_REG] |= PROTOCOL_ERR
            self.regs[COM_IRQ_REG] |= ERR_IRQ | IDLE_IRQ
            self._set_command(CMD_IDLE)
            return
        key_type, number, key, uid4 = data[0], data[1], data[2:8], data[8:12]
        outcomes = [
            card.authenticate(key_type, number, key, uid4)
            if card.min_rx_gain_db <= self.rx_gain_db else None
            for card in self._cards_hearing()
        ]
        self.air_log.append(AirFrame(now, "MFAuthent", data[:2], 0, self.crypto1_on,
                                     sum(o is not None for o in outcomes)))
        self._count_frame()
        t_cmd = now + airtime_s(32)  # AUTH + CRC
        t_nonce = t_cmd + CARD_FDT_S + airtime_s(32)
        t_token = t_nonce + CARD_FDT_S + airtime_s(64)  # reader nonce + answer
        t_done = t_token + CARD_FDT_S + airtime_s(32)
        timer_on = bool(self.regs[T_MODE_REG] & 0x80)
        if outcomes.count(True) == 1 and False not in outcomes:

            def done() -> None:
                self.regs[STATUS2_REG] |= MF_CRYPTO1_ON
                self.regs[COM_IRQ_REG] |= IDLE_IRQ | RX_IRQ | TX_IRQ
                self._set_command(CMD_IDLE)

            self._schedule(t_done, done)
        elif timer_on:  # nobody answered, or the token was rejected: the timer ends it
            self._start_timer(t_token if False in outcomes else t_cmd)


# ----------------------------------------------------------------------------- fake spidev


class FakeSpiDev:
    """Behaves like `spidev.SpiDev` for the methods a driver uses. The chip, if any, sits on
    (`bus`, `device`); other device nodes in `present` exist but nothing answers on them
    (MISO reads `floating`). Every transaction costs virtual time."""

    def __init__(
        self,
        chip: Mfrc522Emulator | None = None,
        *,
        bus: int = 0,
        device: int = 0,
        present: Iterable[tuple[int, int]] = ((0, 0), (0, 1)),
        floating: int = 0x00,
        clock: VirtualClock | None = None,
        overhead_s: float = 15e-6,
    ) -> None:
        self.chip = chip
        self.chip_address = (bus, device)
        self.present = set(present) | ({(bus, device)} if chip else set())
        self.floating = floating
        self.clock = clock or (chip.clock if chip else VirtualClock())
        self.overhead_s = overhead_s
        self.max_speed_hz = 125_000_000  # the Pi's spidev default: far above the chip's 10 MHz
        self.mode = 0
        self.bits_per_word = 8
        self.lsbfirst = False
        self.cshigh = False
        self.opened: tuple[int, int] | None = None
        self.closed = False
        self.transactions = 0
        self.bytes = 0
        self.log: list[tuple[list[int], list[int]]] = []

    def open(self, bus: int, device: int) -> None:
        if (bus, device) not in self.present:
            raise FileNotFoundError(2, "No such file or directory", f"/dev/spidev{bus}.{device}")
        self.opened = (bus, device)
        self.closed = False

    def close(self) -> None:
        self.opened = None
        self.closed = True

    def xfer2(self, values: list[int], speed_hz: int = 0, delay_usec: int = 0,
              bits_per_word: int = 0) -> list[int]:
        if self.opened is None:
            raise OSError(9, "Bad file descriptor (SpiDev not open)")
        speed = speed_hz or self.max_speed_hz
        if speed > 10_000_000:
            raise SpiProtocolViolation(f"SPI clock {speed} Hz exceeds the MFRC522's 10 MHz")
        if self.mode != 0 or self.lsbfirst or self.bits_per_word != 8:
            raise SpiProtocolViolation("the MFRC522 needs SPI mode 0, MSB first, 8-bit words")
        values = list(values)
        self.transactions += 1
        self.bytes += len(values)
        self.clock.advance(self.overhead_s + 8 * len(values) / speed + delay_usec * 1e-6)
        if self.chip is not None and self.opened == self.chip_address:
            result = self.chip.transfer(values)
        else:
            result = [self.floating] * len(values)
        self.log.append((values, result))
        return result

    xfer = xfer2

    def writebytes(self, values: list[int]) -> None:
        self.xfer2(values)

    def readbytes(self, n: int) -> list[int]:
        return self.xfer2([0] * n)


class FakeSpidevModule:
    """Stands in for the `spidev` module: `SpiDev()` hands out the pre-wired fake."""

    def __init__(self, device: FakeSpiDev) -> None:
        self.device = device
        self.created = 0

    def SpiDev(self) -> FakeSpiDev:  # noqa: N802 (mirrors the real module)
        self.created += 1
        return self.device


# ----------------------------------------------------------------------------- fake RPi.GPIO


class FakeGpio:
    """Stands in for the `RPi.GPIO` module (the subset a driver uses). Output changes are
    recorded with virtual timestamps and forwarded to wired devices (the reset line)."""

    BCM = 11
    BOARD = 10
    OUT = 0
    IN = 1
    HIGH = 1
    LOW = 0
    PUD_OFF = 20
    PUD_DOWN = 21
    PUD_UP = 22

    def __init__(self, clock: VirtualClock | None = None) -> None:
        self.clock = clock or VirtualClock()
        self.mode: int | None = None
        self.warnings = True
        self.directions: dict[int, int] = {}
        self.levels: dict[int, int] = {}
        self.history: list[tuple[float, int, int]] = []
        self._wired: dict[int, Callable[[int], None]] = {}

    def wire(self, pin: int, sink: Callable[[int], None]) -> None:
        self._wired[pin] = sink

    def setmode(self, mode: int) -> None:
        if self.mode is not None and mode != self.mode:
            raise ValueError("A different mode has already been set!")
        self.mode = mode

    def getmode(self) -> int | None:
        return self.mode

    def setwarnings(self, flag: bool) -> None:
        self.warnings = bool(flag)

    def setup(self, channel: int, direction: int, pull_up_down: int = PUD_OFF,
              initial: int = -1) -> None:
        if self.mode is None:
            raise RuntimeError("Please set pin numbering mode using GPIO.setmode(GPIO.BOARD) "
                               "or GPIO.setmode(GPIO.BCM)")
        self.directions[channel] = direction
        if direction == self.OUT:
            self._drive(channel, self.LOW if initial == -1 else initial)

    def output(self, channel: int, value: int) -> None:
        if self.directions.get(channel) != self.OUT:
            raise RuntimeError("The GPIO channel has not been set up as an OUTPUT")
        self._drive(channel, 1 if value else 0)

    def input(self, channel: int) -> int:
        if channel not in self.directions:
            raise RuntimeError("You must setup() the GPIO channel first")
        return self.levels.get(channel, 0)

    def cleanup(self, channel: int | None = None) -> None:
        channels = list(self.directions) if channel is None else [channel]
        for ch in channels:
            self.directions.pop(ch, None)
            # released to an input: the reader module's pull-up keeps NRSTPD high
            if ch in self._wired:
                self._wired[ch](1)
            self.levels.pop(ch, None)

    def _drive(self, channel: int, level: int) -> None:
        self.levels[channel] = level
        self.history.append((self.clock.now, channel, level))
        sink = self._wired.get(channel)
        if sink is not None:
            sink(level)


@dataclass
class Rig:
    """A wired-up bench: chip + cards + SPI + reset line on one virtual clock."""

    chip: Mfrc522Emulator
    spi: FakeSpiDev
    gpio: FakeGpio
    clock: VirtualClock
    reset_pin: int = 25


def make_rig(
    *cards: MifareClassicCard,
    version: int = 0x92,
    bus: int = 0,
    device: int = 0,
    reset_pin: int = 25,
) -> Rig:
    clock = VirtualClock()
    chip = Mfrc522Emulator(version, cards=cards, clock=clock)
    spi = FakeSpiDev(chip, bus=bus, device=device, clock=clock)
    gpio = FakeGpio(clock)
    gpio.wire(reset_pin, chip.set_reset_line)
    return Rig(chip, spi, gpio, clock, reset_pin)
