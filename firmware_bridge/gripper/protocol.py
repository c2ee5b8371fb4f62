"""Dynamixel Protocol 2.0 and the XM430-W350 control table: pure data, no I/O (fuzzed).

The bridge talks to the servo through `dynamixel-sdk`, which owns packet framing on the
host side; this module holds what the SDK does not: the control table (addresses, sizes,
EEPROM/RAM, access), unit conversions, signed views of the unsigned values the SDK
returns, the words for hardware-error bits, and a device-side packet codec that the
simulator's servo emulator uses (the SDK has no device side).

Packet (both directions)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H
    LEN = bytes after the length field (INST + PARAMs + CRC), after byte stuffing
    status packets: INST = 0x55, then an ERROR byte, then PARAMs
    byte stuffing: FF FF FD inside INST..PARAMs is sent as FF FF FD FD
    CRC-16 (polynomial 0x8005, init 0) over everything from the header to the last param

The CRC uses the SDK's own table (`Protocol2PacketHandler.updateCRC`) so that both sides
of the simulated wire agree with the real library by construction. Stuffing, decoding and
framing are written here by hand because the SDK has no device side: its `rxPacket` reads
only status packets from a port, and its `addStuffing` / `removeStuffing` work in place
on fixed-layout lists (and 4.1's transmit path drops `addStuffing`'s result).
"""

from __future__ import annotations

from dataclasses import dataclass

from dynamixel_sdk import Protocol2PacketHandler

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_PACKET = 1024

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93

# Error byte of a status packet.
ERR_ALERT = 0x80          # the device has a hardware error: read Hardware Error Status
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERROR_WORDS = {
    ERR_RESULT_FAIL: "the servo failed to process the instruction",
    ERR_INSTRUCTION: "undefined or incorrect instruction",
    ERR_CRC: "the servo received a packet with a bad CRC",
    ERR_DATA_RANGE: "value out of range",
    ERR_DATA_LENGTH: "data length does not match the address",
    ERR_DATA_LIMIT: "value beyond the limit set in the control table",
    ERR_ACCESS: "address not writable now (read-only, or EEPROM while torque is on)",
}

# Hardware Error Status (address 70) bits and what a line engineer should read.
HW_INPUT_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_MOTOR_ENCODER = 0x08
HW_ELECTRICAL_SHOCK = 0x10
HW_OVERLOAD = 0x20
HW_ERROR_WORDS = {
    HW_INPUT_VOLTAGE: "input voltage out of range",
    HW_OVERHEATING: "overheating",
    HW_MOTOR_ENCODER: "motor encoder fault",
    HW_ELECTRICAL_SHOCK: "electrical shock or circuit fault",
    HW_OVERLOAD: "overload (the load stayed above the motor's rating)",
}

MODEL_XM430_W350 = 1020
POSITION_DEG_PER_TICK = 360.0 / 4096.0
CURRENT_MA_PER_UNIT = 2.69
CURRENT_BASED_POSITION_MODE = 5   # value written to Operating Mode (address 11)
POSITION_MODES = (3, 4, 5)        # position, extended position, current-based position


@dataclass(frozen=True)
class Field:
    address: int
    size: int
    eeprom: bool
    writable: bool
    default: int = 0
    signed: bool = False


# XM430-W350 control table (the addresses the bridge and the SDK's ping/read/write use).
# Checked against the ROBOTIS e-manual's XM430-W350 page (github.com/ROBOTIS-GIT/emanual,
# docs/en/dxl/x/xm430-w350.md): addresses, sizes and defaults of 0-146 and of both indirect
# banks agree. Startup Configuration (60) and Backup Ready (147) are later firmware's; that
# page's version does not list them.
TABLE: dict[str, Field] = {
    "model_number": Field(0, 2, True, False, MODEL_XM430_W350),
    "model_information": Field(2, 4, True, False, 0),
    "firmware_version": Field(6, 1, True, False, 48),
    "id": Field(7, 1, True, True, 1),
    "baud_rate": Field(8, 1, True, True, 1),              # 1 = 57600 bps
    "return_delay_time": Field(9, 1, True, True, 250),
    "drive_mode": Field(10, 1, True, True, 0),
    "operating_mode": Field(11, 1, True, True, 3),
    "secondary_id": Field(12, 1, True, True, 255),
    "protocol_type": Field(13, 1, True, True, 2),
    "homing_offset": Field(20, 4, True, True, 0, signed=True),
    "moving_threshold": Field(24, 4, True, True, 10),
    "temperature_limit": Field(31, 1, True, True, 80),
    "max_voltage_limit": Field(32, 2, True, True, 160),
    "min_voltage_limit": Field(34, 2, True, True, 95),
    "pwm_limit": Field(36, 2, True, True, 885),
    "current_limit": Field(38, 2, True, True, 1193),
    "velocity_limit": Field(44, 4, True, True, 200),
    "max_position_limit": Field(48, 4, True, True, 4095),
    "min_position_limit": Field(52, 4, True, True, 0),
    "shutdown": Field(63, 1, True, True, 0x34),
    "torque_enable": Field(64, 1, False, True, 0),
    "led": Field(65, 1, False, True, 0),
    "status_return_level": Field(68, 1, False, True, 2),
    "registered_instruction": Field(69, 1, False, False, 0),
    "hardware_error_status": Field(70, 1, False, False, 0),
    "velocity_i_gain": Field(76, 2, False, True, 1920),
    "velocity_p_gain": Field(78, 2, False, True, 100),
    "position_d_gain": Field(80, 2, False, True, 0),
    "position_i_gain": Field(82, 2, False, True, 0),
    "position_p_gain": Field(84, 2, False, True, 800),
    "bus_watchdog": Field(98, 1, False, True, 0),
    "goal_pwm": Field(100, 2, False, True, 885, signed=True),
    "goal_current": Field(102, 2, False, True, 1193, signed=True),
    "goal_velocity": Field(104, 4, False, True, 0, signed=True),
    "profile_acceleration": Field(108, 4, False, True, 0),
    "profile_velocity": Field(112, 4, False, True, 0),
    "goal_position": Field(116, 4, False, True, 0, signed=True),
    "realtime_tick": Field(120, 2, False, False, 0),
    "moving": Field(122, 1, False, False, 0),
    "moving_status": Field(123, 1, False, False, 0),    # MOVING_STATUS_* bits
    "present_pwm": Field(124, 2, False, False, 0, signed=True),
    "present_current": Field(126, 2, False, False, 0, signed=True),
    "present_velocity": Field(128, 4, False, False, 0, signed=True),
    "present_position": Field(132, 4, False, False, 0, signed=True),
    "velocity_trajectory": Field(136, 4, False, False, 0, signed=True),
    "position_trajectory": Field(140, 4, False, False, 0, signed=True),
    "present_input_voltage": Field(144, 2, False, False, 120),
    "present_temperature": Field(146, 1, False, False, 30),
    "backup_ready": Field(147, 1, False, False, 0),
}
# XM430-W350 e-manual: the control table also holds "feedforward" gains, the start-up
# configuration and 56 indirect addresses (2 bytes each, pointing at any address) with
# their indirect data bytes, in two banks: 1-28 at 168 / 224, 29-56 at 578 / 634. The
# addresses between the fields are reserved: they read as 0 and refuse writes.
TABLE.update({
    "startup_configuration": Field(60, 1, True, True, 0),
    "feedforward_2nd_gain": Field(88, 2, False, True, 0),
    "feedforward_1st_gain": Field(90, 2, False, True, 0),
})
INDIRECT_BANKS = ((168, 224, 28), (578, 634, 28))   # (first address, first data, count)
for _bank, (_addr, _data, _count) in enumerate(INDIRECT_BANKS):
    for _i in range(_count):
        _n = _bank * 28 + _i + 1
        TABLE[f"indirect_address_{_n}"] = Field(_addr + 2 * _i, 2, False, True, _data + _i)
        TABLE[f"indirect_data_{_n}"] = Field(_data + _i, 1, False, True, 0)
INDIRECT_DATA = {data + i: addr + 2 * i for addr, data, count in INDIRECT_BANKS
                 for i in range(count)}        # indirect data address -> its address field
TABLE_SIZE = 662
ADDRESS = {name: f.address for name, f in TABLE.items()}
BY_ADDRESS = {f.address: (name, f) for name, f in TABLE.items()}

# Moving Status (123), XM430 e-manual: bit 0 the position is within the in-position window,
# bit 1 the profile generator is still running (set from the moment a goal is written).
MOVING_STATUS_IN_POSITION = 0x01
MOVING_STATUS_PROFILE_ONGOING = 0x02

# One read of the block the bridge polls: moving (122) .. present position (132..135).
STATUS_BLOCK_START = 122
STATUS_BLOCK_LEN = 136 - 122
# And the block with torque enable (64) .. hardware error status (70).
HEALTH_BLOCK_START = 64
HEALTH_BLOCK_LEN = 71 - 64


class DxlParseError(ValueError):
    """Bytes that are not a valid Protocol 2.0 packet; the message says why."""


@dataclass(frozen=True)
class Packet:
    dxl_id: int
    instruction: int
    params: bytes
    error: int = 0          # status packets only

    @property
    def is_status(self) -> bool:
        return self.instruction == INST_STATUS


def to_signed(value: int, size: int) -> int:
    """The signed value of an unsigned read (the SDK returns all reads unsigned)."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def to_unsigned(value: int, size: int) -> int:
    bits = 8 * size
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ValueError(f"{value} does not fit in {size} bytes")
    return value & ((1 << bits) - 1)


def le_bytes(value: int, size: int) -> list[int]:
    """Little-endian bytes, as the SDK's write functions take them."""
    u = to_unsigned(value, size)
    return [(u >> (8 * i)) & 0xFF for i in range(size)]


def from_le(data: bytes | list[int], offset: int, size: int, signed: bool = False) -> int:
    value = 0
    for i in range(size):
        value |= (data[offset + i] & 0xFF) << (8 * i)
    return to_signed(value, size) if signed else value


def deg_to_ticks(deg: float) -> int:
    return round(deg / POSITION_DEG_PER_TICK)


def ticks_to_deg(ticks: int) -> float:
    return ticks * POSITION_DEG_PER_TICK


def ma_to_units(ma: float) -> int:
    return round(ma / CURRENT_MA_PER_UNIT)


def units_to_ma(units: int) -> float:
    return units * CURRENT_MA_PER_UNIT


def hardware_error_words(bits: int) -> str:
    """'overload (...)' etc. for the set bits of Hardware Error Status; '' when none."""
    words = [w for bit, w in HW_ERROR_WORDS.items() if bits & bit]
    unknown = bits & ~sum(HW_ERROR_WORDS) & 0xFF
    if unknown:
        words.append(f"unknown hardware error bits 0x{unknown:02x}")
    return ", ".join(words)


def status_error_words(error: int) -> str:
    words = []
    if error & ERR_ALERT:
        words.append("hardware alert")
    code = error & 0x7F
    if code:
        words.append(ERROR_WORDS.get(code, f"unknown error code {code}"))
    return ", ".join(words)


def crc16(data: bytes | bytearray) -> int:
    return Protocol2PacketHandler().updateCRC(0, data, len(data))


def stuff(body: bytes) -> bytes:
    """Byte stuffing: FF FF FD inside the instruction and params gets one more FD."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3:-1] == b"\xff\xff":
            # The header must not appear inside: an extra FD marks it as data. Look back
            # into the already-stuffed output, as the SDK's addStuffing does.
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if (b == 0xFD and i + 1 < len(body) and body[i + 1] == 0xFD and len(out) >= 3
                and out[-3:-1] == b"\xff\xff"):
            i += 1  # skip the stuffed FD
        i += 1
    return bytes(out)


def encode_packet(dxl_id: int, instruction: int, params: bytes = b"",
                  error: int | None = None) -> bytes:
    """One packet with header, stuffing and CRC; pass `error` to build a status packet."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"id {dxl_id} out of range")
    body = bytes([instruction]) + (bytes([error & 0xFF]) if error is not None else b"") + params
    # The SDK stuffs from the instruction on, looking back into the length field and ID;
    # in practice FF FF FD cannot straddle them for sane lengths, so stuffing the body is
    # the same (tested against the SDK).
    stuffed = stuff(body)
    length = len(stuffed) + 2
    packet = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + stuffed
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def encode_status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return encode_packet(dxl_id, INST_STATUS, params, error=error)


def decode_packet(raw: bytes) -> Packet:
    """Decode exactly one whole packet; DxlParseError for anything else."""
    if len(raw) < 10:
        raise DxlParseError(f"packet too short ({len(raw)} bytes)")
    if raw[:4] != HEADER:
        raise DxlParseError(f"bad header {raw[:4].hex(' ')}")
    dxl_id = raw[4]
    if dxl_id > 0xFE:
        raise DxlParseError(f"invalid id {dxl_id}")
    length = raw[5] | (raw[6] << 8)
    if length < 3 or length > MAX_PACKET:
        raise DxlParseError(f"invalid length field {length}")
    if len(raw) != 7 + length:
        raise DxlParseError(f"length field says {7 + length} bytes, packet has {len(raw)}")
    crc = raw[-2] | (raw[-1] << 8)
    expected = crc16(raw[:-2])
    if crc != expected:
        raise DxlParseError(f"CRC mismatch (got 0x{crc:04x}, computed 0x{expected:04x})")
    body = unstuff(raw[7:-2])
    instruction = body[0]
    if instruction == INST_STATUS:
        if len(body) < 2:
            raise DxlParseError("status packet without an error byte")
        return Packet(dxl_id, instruction, bytes(body[2:]), body[1])
    return Packet(dxl_id, instruction, bytes(body[1:]))


@dataclass(frozen=True)
class Corrupt:
    """A framed packet whose CRC or layout was wrong (the device answers ERR_CRC)."""

    dxl_id: int
    reason: str


class PacketFramer:
    """Finds packets in a byte stream: skips noise, waits for whole packets, checks CRCs."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[Packet | Corrupt]:
        self._buf.extend(data)
        out: list[Packet | Corrupt] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                keep = 3  # a header may be split across two reads
                if len(self._buf) > keep:
                    self.skipped_bytes += len(self._buf) - keep
                    del self._buf[:-keep]
                return out
            if start:
                self.skipped_bytes += start
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > MAX_PACKET:
                self.skipped_bytes += 1
                del self._buf[:1]
                continue
            if len(self._buf) < 7 + length:
                return out
            raw = bytes(self._buf[: 7 + length])
            del self._buf[: 7 + length]
            try:
                out.append(decode_packet(raw))
            except DxlParseError as exc:
                out.append(Corrupt(raw[4], str(exc)))

    def clear(self) -> None:
        self._buf.clear()
