"""CiA 402 (drives and motion control) as pure functions: no I/O, fuzzable.

Both sides use this module: the gantry bridge (host side: which controlword takes a
drive one step closer to OPERATION ENABLED) and the simulator's drive emulator
(device side: which state a controlword moves the drive to, which statusword it
reports). The state machine follows CiA 402 part 2, figure "Power drive system
finite state automaton", transitions 0-16.

Object dictionary indices of the objects the gantry uses, and the object dictionary
itself (built in code rather than shipped as an EDS so that bridge and emulator
cannot drift apart), are at the bottom.
"""

from __future__ import annotations

from enum import Enum

import canopen
from canopen.objectdictionary import (
    INTEGER8,
    INTEGER32,
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    ODVariable,
)

# --- object dictionary indices ------------------------------------------------------
ERROR_REGISTER = 0x1001
PRODUCER_HEARTBEAT_TIME = 0x1017
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
PROFILE_VELOCITY = 0x6081
PROFILE_ACCELERATION = 0x6083
FOLLOWING_ERROR_ACTUAL = 0x60F4

PROFILE_POSITION_MODE = 1

# Process data: the emulated drives transmit their default TPDO mapping (as most drives
# ship): TPDO1 (0x180 + id) = statusword u16 + position actual i32, TPDO2 (0x280 + id) =
# following error actual i32 + velocity actual i32. Transmitted every PDO_PERIOD_S.
TPDO1_BASE = 0x180
TPDO2_BASE = 0x280
EMCY_BASE = 0x80
HEARTBEAT_BASE = 0x700

# EMCY error codes (CiA 301 / 402) the drives raise.
EMCY_FOLLOWING_ERROR = 0x8611
EMCY_OVERCURRENT = 0x2310
EMCY_NO_ERROR = 0x0000

# --- controlword ----------------------------------------------------------------------
CW_SWITCH_ON = 0x0001
CW_ENABLE_VOLTAGE = 0x0002
CW_QUICK_STOP = 0x0004        # active low: 0 requests a quick stop
CW_ENABLE_OPERATION = 0x0008
CW_NEW_SET_POINT = 0x0010     # profile position: rising edge takes a new target
CW_CHANGE_SET_IMMEDIATELY = 0x0020
CW_RELATIVE = 0x0040
CW_FAULT_RESET = 0x0080       # rising edge
CW_HALT = 0x0100

SHUTDOWN = 0x0006
SWITCH_ON = 0x0007
DISABLE_VOLTAGE = 0x0000
QUICK_STOP = 0x0002
DISABLE_OPERATION = 0x0007
ENABLE_OPERATION = 0x000F
FAULT_RESET = 0x0080

# --- statusword -----------------------------------------------------------------------
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020        # active low: 0 while a quick stop is active
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_SET_POINT_ACK = 0x1000     # profile position
SW_FOLLOWING_ERROR = 0x2000   # profile position


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# (mask, value) of the state bits in the statusword, CiA 402 table "State coding".
_STATE_CODING: list[tuple[int, int, State]] = [
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
]

_STATE_BITS: dict[State, int] = {state: value for _, value, state in _STATE_CODING}


def state_from_statusword(statusword: int) -> State | None:
    """The drive state a statusword reports; None for a bit pattern CiA 402 does not define."""
    for mask, value, state in _STATE_CODING:
        if statusword & mask == value:
            return state
    return None


def statusword_for(state: State, *, target_reached: bool = False, set_point_ack: bool = False,
                   following_error: bool = False, warning: bool = False,
                   internal_limit: bool = False, remote: bool = True) -> int:
    """The statusword a drive in `state` reports, with the mode-specific bits given."""
    sw = _STATE_BITS[state]
    if state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                 State.FAULT_REACTION_ACTIVE, State.FAULT):
        sw |= SW_VOLTAGE_ENABLED
    if state in (State.SWITCH_ON_DISABLED, State.NOT_READY_TO_SWITCH_ON):
        sw |= SW_QUICK_STOP  # not in quick stop; bit is "don't care" for these states
    for flag, bit in ((target_reached, SW_TARGET_REACHED), (set_point_ack, SW_SET_POINT_ACK),
                      (following_error, SW_FOLLOWING_ERROR), (warning, SW_WARNING),
                      (internal_limit, SW_INTERNAL_LIMIT), (remote, SW_REMOTE)):
        if flag:
            sw |= bit
    return sw & 0xFFFF


class Command(Enum):
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"
    SWITCH_ON_AND_ENABLE = "switch on + enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    DISABLE_OPERATION = "disable operation"
    ENABLE_OPERATION = "enable operation"
    FAULT_RESET = "fault reset"


def decode_command(controlword: int, previous: int = 0) -> Command:
    """The device control command a controlword carries (CiA 402 table "Command coding").

    Fault reset acts on the rising edge of bit 7; while bit 7 stays high the other bits
    are read as usual.
    """
    cw = controlword & 0xFFFF
    if cw & CW_FAULT_RESET and not previous & CW_FAULT_RESET:
        return Command.FAULT_RESET
    if not cw & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not cw & CW_QUICK_STOP:
        return Command.QUICK_STOP
    low = cw & 0x0F
    if low & 0x07 == 0x06:
        return Command.SHUTDOWN
    if low == 0x07:
        return Command.SWITCH_ON  # also "disable operation" when operation is enabled
    return Command.ENABLE_OPERATION  # 0x0F


def next_state(state: State, command: Command) -> State:
    """The device side: the state a drive in `state` goes to on `command`.

    NOT READY TO SWITCH ON and FAULT REACTION ACTIVE leave by themselves (transitions 1
    and 14); the emulator calls `settle` for that. A command a state does not accept
    leaves it where it is, as a real drive does.
    """
    if state is State.FAULT:
        return State.SWITCH_ON_DISABLED if command is Command.FAULT_RESET else State.FAULT
    if state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
        return state
    if command is Command.DISABLE_VOLTAGE:
        return State.SWITCH_ON_DISABLED                                   # 7, 9, 10, 12
    if state is State.SWITCH_ON_DISABLED:
        return State.READY_TO_SWITCH_ON if command is Command.SHUTDOWN else state  # 2
    if state is State.READY_TO_SWITCH_ON:
        if command is Command.SWITCH_ON:
            return State.SWITCHED_ON                                      # 3
        if command is Command.ENABLE_OPERATION:
            return State.OPERATION_ENABLED                                # 3 + 4
        if command is Command.QUICK_STOP:
            return State.SWITCH_ON_DISABLED                               # 7
        return state
    if state is State.SWITCHED_ON:
        if command is Command.ENABLE_OPERATION:
            return State.OPERATION_ENABLED                                # 4
        if command is Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON                               # 6
        if command is Command.QUICK_STOP:
            return State.SWITCH_ON_DISABLED                               # 10
        return state
    if state is State.OPERATION_ENABLED:
        if command is Command.SWITCH_ON:
            return State.SWITCHED_ON                                      # 5
        if command is Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON                               # 8
        if command is Command.QUICK_STOP:
            return State.QUICK_STOP_ACTIVE                                # 11
        return state
    if state is State.QUICK_STOP_ACTIVE:
        if command is Command.ENABLE_OPERATION:
            return State.OPERATION_ENABLED                                # 16
        return state
    return state


def settle(state: State) -> State:
    """Transitions the drive takes by itself: 0+1 after power-up, 14 after a fault reaction."""
    if state is State.NOT_READY_TO_SWITCH_ON:
        return State.SWITCH_ON_DISABLED
    if state is State.FAULT_REACTION_ACTIVE:
        return State.FAULT
    return state


def controlword_towards_enabled(state: State | None) -> int | None:
    """The host side: the controlword that takes a drive one step towards OPERATION ENABLED.

    None when it is there already, or when the drive must get there by itself
    (NOT READY TO SWITCH ON, FAULT REACTION ACTIVE) or reports an undefined state.
    """
    if state is State.FAULT:
        return FAULT_RESET
    if state is State.SWITCH_ON_DISABLED:
        return SHUTDOWN
    if state is State.READY_TO_SWITCH_ON:
        return SWITCH_ON
    if state in (State.SWITCHED_ON, State.QUICK_STOP_ACTIVE):
        return ENABLE_OPERATION
    return None


def describe_statusword(statusword: int) -> str:
    """A statusword in words, for logs and fault reasons."""
    state = state_from_statusword(statusword)
    words = [state.value if state else f"undefined state bits 0x{statusword & 0x6F:02X}"]
    for bit, name in ((SW_WARNING, "warning"), (SW_TARGET_REACHED, "target reached"),
                      (SW_INTERNAL_LIMIT, "internal limit"),
                      (SW_FOLLOWING_ERROR, "following error")):
        if statusword & bit:
            words.append(name)
    return ", ".join(words)


# --- the object dictionary ------------------------------------------------------------

_OBJECTS: list[tuple[int, str, int, bool, int]] = [
    # index, name, data type, writable, default
    (ERROR_REGISTER, "Error register", UNSIGNED8, False, 0),
    (PRODUCER_HEARTBEAT_TIME, "Producer heartbeat time", UNSIGNED16, True, 0),
    (ERROR_CODE, "Error code", UNSIGNED16, False, 0),
    (CONTROLWORD, "Controlword", UNSIGNED16, True, 0),
    (STATUSWORD, "Statusword", UNSIGNED16, False, 0),
    (QUICK_STOP_OPTION_CODE, "Quick stop option code", INTEGER8, True, 2),
    (MODES_OF_OPERATION, "Modes of operation", INTEGER8, True, 0),
    (MODES_OF_OPERATION_DISPLAY, "Modes of operation display", INTEGER8, False, 0),
    (POSITION_ACTUAL, "Position actual value", INTEGER32, False, 0),
    (FOLLOWING_ERROR_WINDOW, "Following error window", UNSIGNED32, True, 20_000),
    (VELOCITY_ACTUAL, "Velocity actual value", INTEGER32, False, 0),
    (TARGET_POSITION, "Target position", INTEGER32, True, 0),
    (PROFILE_VELOCITY, "Profile velocity", UNSIGNED32, True, 100_000),
    (PROFILE_ACCELERATION, "Profile acceleration", UNSIGNED32, True, 2_000_000),
    (FOLLOWING_ERROR_ACTUAL, "Following error actual value", INTEGER32, False, 0),
]


def object_dictionary() -> canopen.ObjectDictionary:
    """The gantry drives' object dictionary (the subset of CiA 301/402 the cell uses)."""
    od = canopen.ObjectDictionary()
    for index, name, data_type, writable, default in _OBJECTS:
        var = ODVariable(name, index, 0)
        var.data_type = data_type
        var.access_type = "rw" if writable else "ro"
        var.default = default
        od.add_object(var)
    return od
