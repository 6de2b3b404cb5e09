"""CiA 402 drive state machine: statusword/controlword coding and the transition logic of a drive.

Pure logic with no CAN: the EPOS4 emulator runs it, the master uses `decode_statusword`, and tests
can drive it directly. State names are the strings canopen's `BaseNode402.state` uses, so values
from either side compare equal.

Statusword decode (CiA 402): mask 0x4F: 0x00 not ready to switch on, 0x40 switch on disabled,
0x0F fault reaction active, 0x08 fault; mask 0x6F: 0x21 ready to switch on, 0x23 switched on,
0x27 operation enabled, 0x07 quick stop active.

Controlword commands (bits 7 fault reset, 3 enable operation, 2 quick stop (active low),
1 enable voltage, 0 switch on): shutdown 0bx110 (0x06), switch on 0b0111 (0x07), enable operation
0b1111 (0x0F), disable voltage 0bxx0x (0x00), quick stop 0bx01x (0x02), disable operation 0b0111
(0x07 from operation enabled); a 0 -> 1 edge of bit 7 (0x80) resets a fault.

Transitions (numbers as in CiA 402): 0 start -> not ready, 1 not ready -> switch on disabled
(automatic), 2 SOD -> RTSO (shutdown), 3 RTSO -> SO (switch on), 4 SO -> OE (enable operation),
5 OE -> SO (disable operation), 6 SO -> RTSO (shutdown), 7 RTSO -> SOD (quick stop or disable
voltage), 8 OE -> RTSO (shutdown), 9 OE -> SOD (disable voltage), 10 SO -> SOD (disable voltage or
quick stop), 11 OE -> QSA (quick stop), 12 QSA -> SOD (disable voltage, or the quick stop completed
with quick stop option 0..4), 13 any -> FRA (fault), 14 FRA -> fault (reaction completed),
15 fault -> SOD (fault reset), 16 QSA -> OE (enable operation, quick stop option 5..8).
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass, field


class DriveState(enum.Enum):
    """CiA 402 power state; the value is canopen's state name."""

    START = "START"
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


#: (mask, value) of the statusword for each state (CiA 402).
STATUSWORD_PATTERN: dict[DriveState, tuple[int, int]] = {
    DriveState.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    DriveState.SWITCH_ON_DISABLED: (0x4F, 0x40),
    DriveState.READY_TO_SWITCH_ON: (0x6F, 0x21),
    DriveState.SWITCHED_ON: (0x6F, 0x23),
    DriveState.OPERATION_ENABLED: (0x6F, 0x27),
    DriveState.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    DriveState.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    DriveState.FAULT: (0x4F, 0x08),
}

# Statusword bits outside the state patterns.
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_OP_MODE_12 = 1 << 12  # CSP/CSV/CST: drive follows the command value; PPM: set-point ack; HMM: attained
SW_OP_MODE_13 = 1 << 13  # CSP/PPM: following error; HMM: homing error

# Controlword commands.
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080
CW_NEW_SETPOINT = 1 << 4  # PPM new set-point / HMM start homing
CW_CHANGE_IMMEDIATELY = 1 << 5  # PPM
CW_RELATIVE = 1 << 6  # PPM
CW_HALT = 1 << 8


def decode_statusword(statusword: int) -> DriveState:
    """The CiA 402 state encoded in a statusword (0x6041). Raises ValueError if none matches."""
    if not 0 <= int(statusword) <= 0xFFFF:
        raise ValueError(f"statusword must be a U16, got {statusword!r}")
    for state, (mask, value) in STATUSWORD_PATTERN.items():
        if statusword & mask == value:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} encodes no CiA 402 state")


@functools.lru_cache(maxsize=4096)
def state_or_none(statusword: int) -> DriveState | None:
    """`decode_statusword`, or None where no state matches; memoised (the master and the backend decode
    every cycle's statuswords, which take few distinct values)."""
    try:
        return decode_statusword(statusword)
    except ValueError:
        return None


def state_bits(state: DriveState) -> int:
    """The statusword bits (within the state mask) that encode `state`."""
    if state is DriveState.START:
        return 0
    return STATUSWORD_PATTERN[state][1]


class Command(enum.Enum):
    """Device control command decoded from a controlword."""

    NONE = "none"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also 'disable operation' from operation enabled
    ENABLE_OPERATION = "enable operation"  # also 'switch on + enable operation' from RTSO
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


def decode_controlword(controlword: int, previous: int) -> Command:
    """Decode the device-control bits of `controlword` given the previous controlword (for the edge).

    While bit 7 is set the command is a fault reset (only its rising edge acts, and only in FAULT).
    """
    if not 0 <= int(controlword) <= 0xFFFF:
        raise ValueError(f"controlword must be a U16, got {controlword!r}")
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET if not previous & CW_FAULT_RESET else Command.NONE
    low = controlword & 0x0F
    if not low & 0b0010:
        return Command.DISABLE_VOLTAGE
    if not low & 0b0100:
        return Command.QUICK_STOP
    if low & 0b0111 == 0b0110:
        return Command.SHUTDOWN
    if low == 0b0111:
        return Command.SWITCH_ON
    if low == 0b1111:
        return Command.ENABLE_OPERATION
    return Command.NONE  # 0b1110 is shutdown (bit 0 = 0), covered above; nothing else is left


@dataclass(frozen=True)
class Transition:
    """One state change: CiA 402 transition number, from and to."""

    number: int
    source: DriveState
    target: DriveState


# (state, command) -> list of (transition number, next state). RTSO + enable operation runs 3 then 4.
_S = DriveState
_C = Command
_TABLE: dict[tuple[DriveState, Command], tuple[tuple[int, DriveState], ...]] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): ((2, _S.READY_TO_SWITCH_ON),),
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): ((3, _S.SWITCHED_ON),),
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): ((3, _S.SWITCHED_ON), (4, _S.OPERATION_ENABLED)),
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): ((7, _S.SWITCH_ON_DISABLED),),
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): ((7, _S.SWITCH_ON_DISABLED),),
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): ((4, _S.OPERATION_ENABLED),),
    (_S.SWITCHED_ON, _C.SHUTDOWN): ((6, _S.READY_TO_SWITCH_ON),),
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): ((10, _S.SWITCH_ON_DISABLED),),
    (_S.SWITCHED_ON, _C.QUICK_STOP): ((10, _S.SWITCH_ON_DISABLED),),
    (_S.OPERATION_ENABLED, _C.SWITCH_ON): ((5, _S.SWITCHED_ON),),
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): ((8, _S.READY_TO_SWITCH_ON),),
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): ((9, _S.SWITCH_ON_DISABLED),),
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): ((11, _S.QUICK_STOP_ACTIVE),),
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): ((12, _S.SWITCH_ON_DISABLED),),
    (_S.FAULT, _C.FAULT_RESET): ((15, _S.SWITCH_ON_DISABLED),),
}

#: Quick stop option codes (0x605A) that stay in QUICK STOP ACTIVE after the stop (5..8).
QUICK_STOP_OPTIONS_STAY = frozenset({5, 6, 7, 8})
QUICK_STOP_OPTIONS = frozenset(range(0, 9))


@dataclass
class Cia402StateMachine:
    """The device side of the CiA 402 state machine.

    quick_stop_option: 0x605A; 0 disables the drive at once (QSA -> SOD immediately), 1..4 stop then
    go to SOD, 5..8 stop and stay in QSA (from where enable operation returns to OE, transition 16).
    `history` records every transition taken.
    """

    quick_stop_option: int = 6
    state: DriveState = DriveState.START
    history: list[Transition] = field(default_factory=list)
    _last_controlword: int = 0

    def _go(self, number: int, target: DriveState) -> Transition:
        t = Transition(number, self.state, target)
        self.state = target
        self.history.append(t)
        return t

    def power_on(self) -> list[Transition]:
        """Power-on or application reset: transitions 0 and 1, ending in SWITCH ON DISABLED."""
        self.state = DriveState.START
        self._last_controlword = 0
        return [self._go(0, DriveState.NOT_READY_TO_SWITCH_ON), self._go(1, DriveState.SWITCH_ON_DISABLED)]

    def controlword(self, controlword: int) -> list[Transition]:
        """Apply a controlword; return the transitions it caused (possibly none)."""
        if self.quick_stop_option not in QUICK_STOP_OPTIONS:
            raise ValueError(f"quick_stop_option must be 0..8, got {self.quick_stop_option!r}")
        command = decode_controlword(controlword, self._last_controlword)
        self._last_controlword = int(controlword)
        if (
            self.state is DriveState.QUICK_STOP_ACTIVE
            and command is Command.ENABLE_OPERATION
            and self.quick_stop_option in QUICK_STOP_OPTIONS_STAY
        ):
            return [self._go(16, DriveState.OPERATION_ENABLED)]
        steps = _TABLE.get((self.state, command), ())
        done = [self._go(n, s) for n, s in steps]
        if done and done[-1].number == 11 and self.quick_stop_option == 0:
            done.append(self._go(12, DriveState.SWITCH_ON_DISABLED))
        return done

    def fault(self) -> list[Transition]:
        """A fault occurred: transition 13 to FAULT REACTION ACTIVE (no-op if already faulted)."""
        if self.state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT):
            return []
        return [self._go(13, DriveState.FAULT_REACTION_ACTIVE)]

    def fault_reaction_done(self) -> list[Transition]:
        """The fault reaction completed: transition 14 to FAULT."""
        if self.state is not DriveState.FAULT_REACTION_ACTIVE:
            return []
        return [self._go(14, DriveState.FAULT)]

    def quick_stop_done(self) -> list[Transition]:
        """The quick-stop ramp reached standstill: transition 12 for options 1..4, else stay."""
        if self.state is not DriveState.QUICK_STOP_ACTIVE:
            return []
        if self.quick_stop_option in QUICK_STOP_OPTIONS_STAY:
            return []
        return [self._go(12, DriveState.SWITCH_ON_DISABLED)]

    @property
    def power_stage_on(self) -> bool:
        """True when the motor is controlled (operation enabled, quick stop or fault reaction)."""
        return self.state in (
            DriveState.OPERATION_ENABLED,
            DriveState.QUICK_STOP_ACTIVE,
            DriveState.FAULT_REACTION_ACTIVE,
        )

    def statusword(self, extra_bits: int = 0) -> int:
        """Statusword for the current state plus `extra_bits` (bits outside the state masks)."""
        bits = state_bits(self.state)
        if self.power_stage_on:
            bits |= SW_VOLTAGE_ENABLED
        # Bit 5 (quick stop) is part of the 0x6F patterns; FRA/fault/SOD leave it as the pattern says.
        return (bits | (extra_bits & ~0x6F)) & 0xFFFF
