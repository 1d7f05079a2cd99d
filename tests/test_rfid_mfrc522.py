"""The MFRC522 driver against the register-level emulator, and the emulator's own fidelity.

Everything runs on the emulator's virtual clock (the driver's `sleep` advances it), so the
timer-based waits cost no real time.
"""

from __future__ import annotations

import importlib.util
import sys

import pytest
from structlog.testing import capture_logs

from alpha_n_daemon.drivers.base import DeviceMissingError, TagRead, TransientDriverError
from alpha_n_daemon.drivers.mfrc522 import (
    Mfrc522Reader,
    RfidAuthError,
    RfidCollisionError,
    RfidCrcError,
    RfidNakError,
    RfidNoTagError,
    RfidProtocolError,
    RfidTimeoutError,
    wait_for_tag,
)
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.rfid.payload import decode_payload, encode_payload
from tests.fakes.mfrc522_emulator import (
    BIT_FRAMING_REG,
    COLL_REG,
    COM_IRQ_REG,
    COMMAND_REG,
    CONTROL_REG,
    DIV_IRQ_REG,
    ERROR_REG,
    FIFO_DATA_REG,
    FIFO_LEVEL_REG,
    MODE_REG,
    T_MODE_REG,
    T_PRESCALER_REG,
    T_RELOAD_REG_H,
    T_RELOAD_REG_L,
    TX_ASK_REG,
    TX_CONTROL_REG,
    CardState,
    FakeGpio,
    FakeSpiDev,
    FakeSpidevModule,
    MifareClassicCard,
    Rig,
    bytes_to_bits,
    crc_a,
    make_rig,
)

UID4 = bytes.fromhex("DEADBEEF")
UID7 = bytes.fromhex("04A1B2C3D4E580")
UID10 = bytes.fromhex("11223344556677889900")
PAYLOAD = encode_payload("N12", "01-10-11")


def payload_card(uid: bytes = UID4, **kwargs: object) -> MifareClassicCard:
    return MifareClassicCard(uid, blocks={4: PAYLOAD}, **kwargs)  # type: ignore[arg-type]


def make_reader(rig: Rig, **kwargs: object) -> Mfrc522Reader:
    reader = Mfrc522Reader(rig.spi, rig.gpio, sleep=rig.clock.sleep,
                           **kwargs)  # type: ignore[arg-type]
    return reader


# ----------------------------------------------------------------------------- raw register
# access, written independently of the driver, to pin down the emulator's behaviour


class Raw:
    """A minimal hand-rolled host for the emulator's tests (not the driver)."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        rig.spi.open(0, 0)
        rig.spi.max_speed_hz = 1_000_000

    def write(self, reg: int, *values: int) -> None:
        self.rig.spi.xfer2([(reg << 1) & 0x7E, *values])

    def read(self, reg: int) -> int:
        return self.rig.spi.xfer2([0x80 | (reg << 1), 0])[1]

    def setup(self, *, mode_reg: int = 0x3D, t_auto: bool = True) -> None:
        self.write(T_MODE_REG, 0x80 if t_auto else 0x00)
        self.write(T_PRESCALER_REG, 0xA9)
        self.write(T_RELOAD_REG_H, 0x03)
        self.write(T_RELOAD_REG_L, 0xE8)
        self.write(TX_ASK_REG, 0x40)
        self.write(MODE_REG, mode_reg)
        self.write(TX_CONTROL_REG, 0x83)

    def transceive(self, data: bytes, last_bits: int = 0, wait_s: float = 0.03
                   ) -> tuple[int, bytes, int, int]:
        """-> (ComIrqReg, FIFO bytes, RxLastBits, ErrorReg) after `wait_s` of virtual time."""
        self.write(COMMAND_REG, 0x00)
        self.write(COM_IRQ_REG, 0x7F)
        self.write(FIFO_LEVEL_REG, 0x80)
        self.write(FIFO_DATA_REG, *data)
        self.write(BIT_FRAMING_REG, last_bits)
        self.write(COMMAND_REG, 0x0C)
        self.write(BIT_FRAMING_REG, 0x80 | last_bits)
        self.rig.clock.advance(wait_s)
        irq = self.read(COM_IRQ_REG)
        n = self.read(FIFO_LEVEL_REG)
        fifo = bytes(self.read(FIFO_DATA_REG) for _ in range(n))
        return irq, fifo, self.read(CONTROL_REG) & 7, self.read(ERROR_REG)

    def calc_crc(self, data: bytes) -> int:
        self.write(COMMAND_REG, 0x00)
        self.write(DIV_IRQ_REG, 0x04)
        self.write(FIFO_LEVEL_REG, 0x80)
        self.write(FIFO_DATA_REG, *data)
        self.write(COMMAND_REG, 0x03)
        assert self.read(DIV_IRQ_REG) & 0x04
        return self.read(0x22) | (self.read(0x21) << 8)

    def select(self, card: MifareClassicCard) -> None:
        irq, atqa, _, _ = self.transceive(b"\x26", 7)
        assert atqa == card.atqa
        frame = bytes([0x93, 0x70]) + card.cascade_bytes(0)
        _, sak, _, _ = self.transceive(frame + crc_a(frame).to_bytes(2, "little"))
        assert sak[0] == card.sak


def reference_crc_a(data: bytes) -> int:
    """CRC_A the table-free way of ISO/IEC 14443-3 Annex B (byte-wise shift form)."""
    crc = 0x6363
    for byte in data:
        byte ^= crc & 0xFF
        byte = (byte ^ (byte << 4)) & 0xFF
        crc = (crc >> 8) ^ (byte << 8) ^ (byte << 3) ^ (byte >> 4)
    return crc


def test_emulator_crc_a_matches_iso_vectors() -> None:
    assert crc_a(b"\x00\x00") == 0x1EA0  # ISO/IEC 14443-3 Annex B examples
    assert crc_a(b"\x12\x34") == 0xCF26
    assert crc_a(b"\x50\x00").to_bytes(2, "little") == b"\x57\xcd"  # HLTA as sent on air
    for data in (b"\x30\x04", b"\x93\x70\xde\xad\xbe\xef\x22", bytes(range(18))):
        assert crc_a(data) == reference_crc_a(data)


def test_emulator_crc_coprocessor_needs_mode_reg_preset() -> None:
    raw = Raw(make_rig())
    raw.write(MODE_REG, 0x3D)
    assert raw.calc_crc(b"\x50\x00") == 0xCD57
    raw.write(MODE_REG, 0x3F)  # the reset value: preset 0xFFFF
    assert raw.calc_crc(b"\x50\x00") != 0xCD57
    assert raw.calc_crc(b"\x50\x00") == crc_a(b"\x50\x00", 0xFFFF)


def test_emulator_card_rejects_select_with_wrong_crc_preset() -> None:
    card = payload_card()
    rig = make_rig(card)
    raw = Raw(rig)
    raw.setup(mode_reg=0x3F)
    raw.transceive(b"\x26", 7)
    frame = bytes([0x93, 0x70]) + card.cascade_bytes(0)
    irq, sak, _, _ = raw.transceive(frame + raw.calc_crc(frame).to_bytes(2, "little"))
    assert sak == b"" and irq & 0x01  # silence: TimerIRq, no SAK
    assert card.state is CardState.IDLE


def test_emulator_reproduces_every_other_read_fails_with_reqa() -> None:
    card = payload_card()
    rig = make_rig(card)
    raw = Raw(rig)
    raw.setup()
    raw.select(card)
    assert card.state is CardState.ACTIVE
    irq, atqa, _, _ = raw.transceive(b"\x26", 7)  # REQA to an ACTIVE card: silence
    assert atqa == b"" and irq & 0x01
    assert card.state is CardState.IDLE
    irq, atqa, _, _ = raw.transceive(b"\x26", 7)  # ... and only the next one is answered
    assert atqa == card.atqa and irq & 0x20


def test_emulator_halted_card_answers_only_wupa() -> None:
    card = payload_card()
    raw = Raw(make_rig(card))
    raw.setup()
    raw.select(card)
    raw.transceive(b"\x50\x00" + crc_a(b"\x50\x00").to_bytes(2, "little"))
    assert card.state is CardState.HALT
    assert raw.transceive(b"\x26", 7)[1] == b""
    assert raw.transceive(b"\x52", 7)[1] == card.atqa
    assert card.state is CardState.READY


def test_emulator_timer_sets_timer_irq_only_with_tauto() -> None:
    rig = make_rig()
    raw = Raw(rig)
    raw.setup()
    irq, *_ = raw.transceive(b"\x52", 7, wait_s=0.020)
    assert not irq & 0x01  # 25 ms timer still running after 20 ms
    rig.clock.advance(0.006)
    assert raw.read(COM_IRQ_REG) & 0x01
    assert abs(rig.chip.timer_period_s - 0.025) < 1e-4
    raw.setup(t_auto=False)
    irq, *_ = raw.transceive(b"\x52", 7, wait_s=1.0)
    assert irq & 0x21 == 0  # nothing ends an unanswered frame without the timer


def test_emulator_reports_collision_position() -> None:
    a = MifareClassicCard(bytes([0b0101_1111, 1, 2, 3]))
    b = MifareClassicCard(bytes([0b0101_0111, 1, 2, 3]))  # differs in bit 4 (1-based)
    rig = make_rig(a, b)
    raw = Raw(rig)
    raw.setup()
    raw.transceive(b"\x52", 7)
    irq, _, _, error = raw.transceive(b"\x93\x20")
    assert error & 0x08 and irq & 0x02  # CollErr, ErrIRq
    assert raw.read(COLL_REG) & 0x1F == 4


# ----------------------------------------------------------------------------- init


def test_init_configures_the_chip() -> None:
    rig = make_rig()
    reader = make_reader(rig, rx_gain_db=38)
    chip = rig.chip
    assert chip.peek(MODE_REG) == 0x3D and chip.crc_preset == 0x6363
    assert chip.peek(TX_ASK_REG) == 0x40
    assert chip.peek(T_MODE_REG) & 0x80  # TAuto
    assert 0.024 < chip.timer_period_s < 0.026
    assert chip.antenna_on
    assert chip.rx_gain_db == 38
    assert reader.chip_version == "MFRC522 v2.0"
    assert rig.spi.max_speed_hz == 1_000_000 and rig.spi.mode == 0
    # a hard reset pulse on BCM 25: high (setup), low for >= 1 ms, high again
    assert rig.gpio.mode == rig.gpio.BCM
    levels = [(t, level) for t, pin, level in rig.gpio.history if pin == 25]
    assert [level for _, level in levels] == [1, 0, 1]
    assert levels[2][0] - levels[1][0] >= 1e-3
    # and a soft reset, issued only after the chip answered VersionReg
    assert any(command == 0x0F for _, command in chip.command_log)


@pytest.mark.parametrize(("version", "name"), [(0x91, "MFRC522 v1.0"), (0x92, "MFRC522 v2.0")])
def test_genuine_versions_are_named_without_warning(version: int, name: str) -> None:
    rig = make_rig(payload_card(), version=version)
    with capture_logs() as logs:
        reader = make_reader(rig)
    assert reader.chip_version == name
    assert not [e for e in logs if e["log_level"] == "warning"]
    assert reader.poll() == TagRead(UID4, PAYLOAD)


@pytest.mark.parametrize("version", [0x88, 0xB2, 0x12])
def test_clone_versions_warn_and_still_work(version: int) -> None:
    rig = make_rig(payload_card(), version=version)
    with capture_logs() as logs:
        reader = make_reader(rig)
    warnings = [e for e in logs if e["log_level"] == "warning"]
    assert [e["event"] for e in warnings] == ["rfid_reader_clone"]
    assert warnings[0]["version"] == f"0x{version:02x}"
    assert reader.poll() == TagRead(UID4, PAYLOAD)


def test_unknown_version_warns() -> None:
    with capture_logs() as logs:
        reader = make_reader(make_rig(version=0x37))
    assert "0x37" in reader.chip_version
    assert [e["event"] for e in logs if e["log_level"] == "warning"] == [
        "rfid_reader_unknown_version"
    ]


@pytest.mark.parametrize("floating", [0x00, 0xFF])
def test_no_reader_on_the_bus(floating: int) -> None:
    spi = FakeSpiDev(None, floating=floating)
    with pytest.raises(DeviceMissingError, match="no MFRC522 answers on SPI bus 0 device 1"):
        Mfrc522Reader(spi, FakeGpio(spi.clock), device=1, sleep=spi.clock.sleep)
    assert spi.closed


def test_dead_chip_reading_version_zero() -> None:
    rig = make_rig(version=0x00)
    with pytest.raises(DeviceMissingError, match=r"VersionReg read 0x00"):
        make_reader(rig)


def test_missing_spidev_node() -> None:
    spi = FakeSpiDev(None, present=())
    with pytest.raises(DeviceMissingError, match=r"/dev/spidev1\.0"):
        Mfrc522Reader(spi, reset_pin=None, bus=1, sleep=spi.clock.sleep)


def test_reader_vanishing_mid_run_is_device_missing() -> None:
    rig = make_rig(payload_card())
    reader = make_reader(rig)
    rig.chip.set_reset_line(0)  # chip powered down: every read is 0x00
    with pytest.raises(DeviceMissingError, match="bus 0 device 0"):
        reader.poll()


def test_driver_module_imports_no_hardware_modules() -> None:
    assert "spidev" not in sys.modules and "RPi.GPIO" not in sys.modules


def test_without_injected_modules_it_imports_spidev_lazily() -> None:
    if importlib.util.find_spec("spidev") is not None:
        pytest.skip("spidev is installed here")
    with pytest.raises(DeviceMissingError, match="spidev"):
        Mfrc522Reader(reset_pin=None)


def test_from_config_uses_the_given_modules_and_settings() -> None:
    key = bytes.fromhex("A0A1A2A3A4A5")
    card = MifareClassicCard(UID4, keys_a={2: key}, blocks={9: PAYLOAD})
    rig = make_rig(card, bus=1, device=0, reset_pin=17)
    spi_module = FakeSpidevModule(rig.spi)
    cfg = RfidConfig(driver="mfrc522", spi_bus=1, spi_device=0, speed_hz=4_000_000,
                     reset_pin=17, key_a="a0a1a2a3a4a5", data_block=9, rx_gain_db=43)
    reader = Mfrc522Reader.from_config(cfg, spi_module, rig.gpio, sleep=rig.clock.sleep)
    assert spi_module.created == 1 and rig.spi.opened == (1, 0)
    assert rig.spi.max_speed_hz == 4_000_000
    assert rig.chip.rx_gain_db == 43
    assert [pin for _, pin, _ in rig.gpio.history] == [17, 17, 17]
    assert reader.poll() == TagRead(UID4, PAYLOAD)


def test_close_turns_the_antenna_off_and_releases() -> None:
    rig = make_rig()
    reader = make_reader(rig)
    reader.close()
    assert not rig.chip.antenna_on
    assert rig.spi.closed
    assert 25 not in rig.gpio.directions
    reader.close()  # idempotent


# ----------------------------------------------------------------------------- reading


def test_empty_field_poll_waits_on_the_chip_timer_with_few_reads() -> None:
    rig = make_rig()
    reader = make_reader(rig)
    before_reads = rig.chip.reg_reads.get(COM_IRQ_REG, 0)
    t0 = rig.clock.now
    assert reader.poll() is None
    irq_reads = rig.chip.reg_reads[COM_IRQ_REG] - before_reads
    assert 1 <= irq_reads <= 10
    elapsed = rig.clock.now - t0
    assert rig.chip.timer_period_s <= elapsed < rig.chip.timer_period_s + 0.01
    assert reader.stats.empty_polls == 1


def test_chip_that_never_signals_is_a_bounded_timeout() -> None:
    rig = make_rig(payload_card())
    reader = make_reader(rig)
    rig.chip.regs[T_MODE_REG] = 0x00  # timer no longer starts itself
    rig.chip.remove_card(rig.chip.cards[0])
    before = rig.spi.transactions
    with pytest.raises(RfidTimeoutError, match="neither the completion flag nor its timer"):
        reader.poll()
    assert rig.spi.transactions - before < 25


def test_read_round_trip() -> None:
    card = payload_card()
    rig = make_rig(card)
    reader = make_reader(rig)
    result = reader.poll()
    assert result == TagRead(UID4, card.block(4))
    assert decode_payload(result.block).node_id == "N12"  # type: ignore[arg-type]
    assert card.state is CardState.HALT
    assert not rig.chip.crypto1_on
    # HLTA went out encrypted, before Crypto1 was switched off
    halt = [f for f in rig.chip.air_log if f.data[:2] == b"\x50\x00"]
    assert halt and halt[-1].encrypted


def test_resting_tag_is_read_on_every_poll() -> None:
    card = payload_card()
    rig = make_rig(card)
    reader = make_reader(rig)
    results = [reader.poll() for _ in range(10)]
    assert results == [TagRead(UID4, PAYLOAD)] * 10
    assert reader.stats.tag_reads == 10 and reader.stats.errors == {}
    wakeups = [f for f in rig.chip.air_log if f.tx_last_bits == 7]
    assert [f.data for f in wakeups] == [b"\x52"] * 10  # WUPA every time, never REQA


def test_spi_cost_per_successful_read() -> None:
    rig = make_rig(payload_card())
    reader = make_reader(rig)
    costs = []
    for _ in range(3):
        stats, spi_before, bytes_before = reader.stats.snapshot(), rig.spi.transactions, \
            rig.spi.bytes
        assert reader.poll() is not None
        # the driver's counters agree with the bus's own
        assert reader.stats.spi_transactions - stats.spi_transactions == \
            rig.spi.transactions - spi_before
        assert reader.stats.spi_bytes - stats.spi_bytes == rig.spi.bytes - bytes_before
        costs.append((rig.spi.transactions - spi_before, rig.spi.bytes - bytes_before))
    cold, warm, again = costs
    assert warm == again  # steady state with the CRC cache warm
    assert cold[0] <= 85 and warm[0] <= 55
    assert warm[1] <= 180


@pytest.mark.parametrize("uid", [UID7, UID10], ids=["7-byte", "10-byte"])
def test_multi_cascade_uids(uid: bytes) -> None:
    card = payload_card(uid)
    rig = make_rig(card)
    reader = make_reader(rig)
    assert reader.poll() == TagRead(uid, PAYLOAD)
    assert reader.poll() == TagRead(uid, PAYLOAD)


def test_non_classic_tag_is_foreign_without_auth() -> None:
    card = MifareClassicCard(UID7, sak=0x00)  # answers like an Ultralight
    rig = make_rig(card)
    reader = make_reader(rig)
    assert reader.poll() == TagRead(UID7, None)
    assert not [entry for entry in card.log if entry.startswith("AUTH")]
    assert reader.stats.foreign_tags == 1


def test_wrong_key_is_a_foreign_tag_for_poll_and_an_auth_error_for_read_block() -> None:
    card = payload_card(keys_a={1: bytes.fromhex("0123456789AB")})
    rig = make_rig(card)
    reader = make_reader(rig)
    assert reader.poll() == TagRead(UID4, None)
    assert not rig.chip.crypto1_on
    assert "AUTH sector 1 failed" in card.log
    assert reader.poll() == TagRead(UID4, None)  # not stuck
    with pytest.raises(RfidAuthError, match="wrong key A for sector 1"):
        reader.read_block(4)
    assert not rig.chip.crypto1_on


def test_right_custom_key() -> None:
    key = bytes.fromhex("0123456789AB")
    rig = make_rig(payload_card(keys_a={1: key}))
    assert make_reader(rig, key_a=key).poll() == TagRead(UID4, PAYLOAD)


def test_removal_mid_read_then_back() -> None:
    card = payload_card()
    rig = make_rig(card)
    reader = make_reader(rig)
    rig.chip.remove_after_frames(card, 4)  # WUPA, ANTICOLLISION, SELECT, AUTH: gone at READ
    with pytest.raises(RfidTimeoutError, match="reading block 4"):
        reader.poll()
    assert not rig.chip.crypto1_on
    assert reader.stats.errors == {"RfidTimeoutError": 1}
    assert reader.poll() is None
    rig.chip.add_card(card)
    assert reader.poll() == TagRead(UID4, PAYLOAD)


def test_removal_after_wakeup() -> None:
    card = payload_card()
    rig = make_rig(card)
    reader = make_reader(rig)
    rig.chip.remove_after_frames(card, 1)
    with pytest.raises(RfidTimeoutError, match="anticollision"):
        reader.poll()


def test_removal_during_authentication_is_an_auth_error_not_a_foreign_tag() -> None:
    card = payload_card()
    rig = make_rig(card)
    reader = make_reader(rig)
    rig.chip.remove_after_frames(card, 3)  # gone by the time MFAuthent runs
    with pytest.raises(RfidAuthError):
        reader.poll()


def test_two_tags_collide() -> None:
    a = payload_card(bytes.fromhex("86A083EE"))
    b = payload_card(bytes.fromhex("169A0A3B"))
    rig = make_rig(a, b)
    reader = make_reader(rig)
    # first differing bit, LSB first: 0x86 ^ 0x16 = 0x90 -> bit 5 (1-based)
    with pytest.raises(RfidCollisionError, match="differ at bit 5 of cascade level 1"):
        reader.poll()
    assert isinstance(RfidCollisionError("x"), TransientDriverError)
    rig.chip.remove_card(b)
    assert reader.poll() == TagRead(a.uid, PAYLOAD)


def test_tags_of_different_uid_sizes_collide() -> None:
    rig = make_rig(payload_card(UID4), payload_card(UID7))  # ATQAs differ too (tolerated)
    with pytest.raises(RfidCollisionError):
        make_reader(rig).poll()


def test_garbled_block_is_a_crc_error() -> None:
    rig = make_rig(payload_card())
    reader = make_reader(rig)
    rig.chip.corrupt_next_reply(min_bits=18 * 8)
    with pytest.raises(RfidCrcError, match="READ block 4"):
        reader.poll()
    assert reader.poll() == TagRead(UID4, PAYLOAD)


def test_garbled_uid_is_a_bcc_error() -> None:
    rig = make_rig(payload_card())
    reader = make_reader(rig)
    rig.chip.corrupt_next_reply(min_bits=40)
    with pytest.raises(RfidCrcError, match="BCC"):
        reader.poll()


def test_receiver_gain_decides_whether_a_weak_tag_is_heard() -> None:
    rig = make_rig(payload_card(min_rx_gain_db=43))
    assert make_reader(rig, rx_gain_db=33).poll() is None
    rig2 = make_rig(payload_card(min_rx_gain_db=43))
    assert make_reader(rig2, rx_gain_db=48).poll() == TagRead(UID4, PAYLOAD)


# ----------------------------------------------------------------------------- writing


def test_write_round_trip() -> None:
    card = MifareClassicCard(UID4)
    rig = make_rig(card)
    reader = make_reader(rig)
    data = encode_payload("dock_2", "00-10-11")
    assert reader.write_block(4, data) == UID4
    assert card.block(4) == data  # the card's memory, not the driver's word
    assert reader.read_block(4) == TagRead(UID4, data)
    assert reader.poll() == TagRead(UID4, data)
    other = bytes(range(16))
    assert reader.write_block(62, other) == UID4 and card.block(62) == other
    assert card.block(4) == data
    assert not rig.chip.crypto1_on and card.state is CardState.HALT


@pytest.mark.parametrize("block", [0, 3, 7, 11, 63, 64, -1])
def test_refuses_block_zero_trailers_and_out_of_range(block: int) -> None:
    card = MifareClassicCard(UID4)
    rig = make_rig(card)
    reader = make_reader(rig)
    before = [card.block(i) for i in range(64)]
    transactions = rig.spi.transactions
    with pytest.raises(ValueError, match=f"block {block}"):
        reader.write_block(block, bytes(16))
    assert rig.spi.transactions == transactions  # refused before any radio traffic
    assert [card.block(i) for i in range(64)] == before


def test_write_needs_16_bytes() -> None:
    reader = make_reader(make_rig(MifareClassicCard(UID4)))
    with pytest.raises(ValueError, match="16 bytes"):
        reader.write_block(4, b"short")


def test_write_nak_is_typed() -> None:
    card = MifareClassicCard(UID4, read_only_blocks={5})
    rig = make_rig(card)
    reader = make_reader(rig)
    with pytest.raises(RfidNakError, match="WRITE block 5"):
        reader.write_block(5, bytes(range(16)))
    assert card.block(5) == bytes(16)
    assert reader.write_block(6, bytes(range(16))) == UID4  # the reader recovers


def test_removal_mid_write_leaves_the_block_unchanged() -> None:
    card = MifareClassicCard(UID4)
    rig = make_rig(card)
    reader = make_reader(rig)
    rig.chip.remove_after_frames(card, 5)  # WUPA, AC, SELECT, AUTH, WRITE phase 1
    with pytest.raises(RfidTimeoutError, match="WRITE block 4"):
        reader.write_block(4, PAYLOAD)
    assert card.block(4) == bytes(16)


def test_read_and_write_without_a_tag() -> None:
    reader = make_reader(make_rig())
    with pytest.raises(RfidNoTagError):
        reader.read_block()
    with pytest.raises(RfidNoTagError):
        reader.write_block(4, PAYLOAD)


def test_write_to_non_classic_is_refused() -> None:
    reader = make_reader(make_rig(MifareClassicCard(UID7, sak=0x20)))
    with pytest.raises(RfidProtocolError, match="not a MIFARE Classic"):
        reader.write_block(4, PAYLOAD)


def test_wait_for_tag() -> None:
    card = payload_card()
    rig = make_rig()
    reader = make_reader(rig)
    t0 = rig.clock.now
    assert wait_for_tag(reader, 0.2, clock=rig.clock.monotonic, sleep=rig.clock.sleep) is None
    assert rig.clock.now - t0 >= 0.2
    rig.chip.add_card(card)
    rig.chip.remove_after_frames(card, 1)  # first attempt fails transiently ...
    assert wait_for_tag(reader, 0.2, clock=rig.clock.monotonic, sleep=rig.clock.sleep) is None
    rig.chip.add_card(card)  # ... and a tag that stays is found
    found = wait_for_tag(reader, 1.0, clock=rig.clock.monotonic, sleep=rig.clock.sleep)
    assert found == TagRead(UID4, PAYLOAD)


def test_bits_helpers_round_trip() -> None:
    assert bytes_to_bits(b"\x52", 7) == [0, 1, 0, 0, 1, 0, 1]
