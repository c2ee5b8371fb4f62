"""Protocol 2.0 codec against the real dynamixel-sdk, signed views, words; fuzzed."""

from __future__ import annotations

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from firmware_bridge.gripper import protocol as p


class WirePort:
    """Stands in for the SDK's PortHandler: records what it writes, serves canned bytes."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.written = b""
        self.incoming = bytearray(incoming)
        self.is_using = False

    def clearPort(self) -> None:  # noqa: N802 - the SDK's names
        pass

    def writePort(self, packet: list[int]) -> int:  # noqa: N802
        self.written += bytes(packet)
        return len(packet)

    def readPort(self, length: int) -> list[int]:  # noqa: N802
        out = list(self.incoming[:length])
        del self.incoming[:length]
        return out

    def isPacketTimeout(self) -> bool:  # noqa: N802
        return True


sdk = PacketHandler(2.0)


def test_crc_matches_the_published_example() -> None:
    # ROBOTIS e-manual, Protocol 2.0 ping example: FF FF FD 00 01 03 00 01 19 4E
    assert p.crc16(bytes.fromhex("ffff fd00 0103 0001")) == 0x4E19
    assert p.encode_packet(1, p.INST_PING) == bytes.fromhex("ffff fd00 0103 0001 194e")


@given(st.integers(1, 252), st.integers(0, 140), st.binary(min_size=1, max_size=12))
def test_write_packets_equal_the_sdks(dxl_id: int, address: int, data: bytes) -> None:
    assume(b"\xff\xff\xfd" not in bytes([address & 0xFF, address >> 8]) + data)
    port = WirePort()
    sdk.writeTxOnly(port, dxl_id, address, len(data), list(data))
    ours = p.encode_packet(dxl_id, p.INST_WRITE, bytes([address & 0xFF, address >> 8]) + data)
    assert ours == port.written


def test_stuffing_of_a_header_inside_the_data() -> None:
    params = bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00])
    ours = p.encode_packet(1, p.INST_WRITE, params)
    assert b"\xff\xff\xfd\xfd" in ours and ours[5] == 3 + 6 + 1  # length counts the extra FD
    assert p.decode_packet(ours).params == params
    # dynamixel-sdk 4.1 drops the result of its own addStuffing on transmit (it rebinds a
    # local list), so it sends such data unstuffed; the device side must accept that too.
    port = WirePort()
    sdk.writeTxOnly(port, 1, 0x74, 4, list(params[2:]))
    assert p.decode_packet(port.written).params == params


@given(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=40))
def test_status_packets_are_accepted_by_the_sdk(dxl_id: int, error: int, params: bytes) -> None:
    packet = p.encode_status(dxl_id, error, params)
    rx, result = sdk.rxPacket(WirePort(packet), False)
    assert result == COMM_SUCCESS
    assert rx[4] == dxl_id and rx[8] == error
    assert bytes(rx[9:9 + len(params)]) == params
    decoded = p.decode_packet(packet)
    assert (decoded.dxl_id, decoded.error, decoded.params) == (dxl_id, error, params)


def test_a_flipped_crc_is_refused_by_both_sides() -> None:
    packet = bytearray(p.encode_status(1, 0, b"\x01\x02"))
    packet[-2] ^= 0xFF
    with pytest.raises(p.DxlParseError, match="CRC"):
        p.decode_packet(bytes(packet))
    assert sdk.rxPacket(WirePort(bytes(packet)), False)[1] != COMM_SUCCESS


@pytest.mark.parametrize("value, size, signed", [
    (0xFFFF, 2, -1), (0xFF6A, 2, -150), (0x7FFF, 2, 32767), (0xFFFFFFCE, 4, -50),
    (2048, 4, 2048), (0x80000000, 4, -(1 << 31)),
])
def test_signed_views_of_unsigned_reads(value: int, size: int, signed: int) -> None:
    assert p.to_signed(value, size) == signed
    assert p.to_unsigned(signed, size) == value


@given(st.integers(-(1 << 31), (1 << 31) - 1))
def test_le_round_trip(value: int) -> None:
    assert p.from_le(p.le_bytes(value, 4), 0, 4, signed=True) == value


def test_units_and_words() -> None:
    assert p.ticks_to_deg(4096) == pytest.approx(360.0)
    assert p.deg_to_ticks(90.0) == 1024
    assert p.units_to_ma(p.ma_to_units(150.0)) == pytest.approx(150.0, abs=1.5)
    assert "overload" in p.hardware_error_words(p.HW_OVERLOAD)
    assert "overheating" in p.hardware_error_words(p.HW_OVERLOAD | p.HW_OVERHEATING)
    assert p.hardware_error_words(0) == ""
    assert "0x40" in p.hardware_error_words(0x40)
    assert "hardware alert" in p.status_error_words(0x80 | p.ERR_ACCESS)
    assert "not writable" in p.status_error_words(p.ERR_ACCESS)


def test_control_table_fields_do_not_overlap() -> None:
    spans = sorted((f.address, f.address + f.size) for f in p.TABLE.values())
    assert all(a_end <= b_start for (_, a_end), (b_start, _) in zip(spans, spans[1:],
                                                                      strict=False))
    assert spans[-1][1] <= p.TABLE_SIZE
    assert p.ADDRESS["goal_position"] == 116 and p.ADDRESS["present_current"] == 126


def test_framer_finds_packets_in_noise_and_reports_corrupt_ones() -> None:
    good = p.encode_packet(1, p.INST_READ, bytes([132, 0, 4, 0]))
    bad = bytearray(good)
    bad[-1] ^= 0x01
    framer = p.PacketFramer()
    items = framer.feed(b"\x00\xff\x13" + good[:5])
    assert items == []
    items = framer.feed(good[5:] + bytes(bad) + b"\xff\xff")
    assert isinstance(items[0], p.Packet) and items[0].params == bytes([132, 0, 4, 0])
    assert isinstance(items[1], p.Corrupt) and "CRC" in items[1].reason
    assert framer.skipped_bytes == 3


@settings(max_examples=500)
@given(st.binary(max_size=64))
def test_fuzz_decode_raises_only_the_documented_error(data: bytes) -> None:
    try:
        packet = p.decode_packet(data)
    except p.DxlParseError as exc:
        assert str(exc)
        return
    assert 0 <= packet.dxl_id <= 0xFE


@settings(max_examples=300)
@given(st.binary(max_size=32), st.integers(0, 31))
def test_fuzz_decode_of_a_damaged_valid_packet(noise: bytes, cut: int) -> None:
    params = b"\x10\x20\xff\xff\xfd\x30"
    packet = p.encode_status(1, 0, params)
    assert p.decode_packet(packet).params == params
    damaged = packet[:cut] + packet[cut + 1:]
    for data in (packet + noise, damaged):
        if data != packet:
            with pytest.raises(p.DxlParseError):
                p.decode_packet(data)


@settings(max_examples=300)
@given(st.lists(st.binary(max_size=40), max_size=8))
def test_fuzz_framer_never_raises(chunks: list[bytes]) -> None:
    framer = p.PacketFramer()
    for chunk in chunks:
        for item in framer.feed(chunk):
            assert isinstance(item, p.Packet | p.Corrupt)
