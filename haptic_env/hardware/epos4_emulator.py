"""EPOS4 emulator: CANopen slaves (CiA 301 + CiA 402) for python-can buses, driving an injected plant.

`Epos4RigEmulator` puts one `Epos4DriveEmulator` per node id on one canopen `Network` (its own
python-can bus, e.g. `interface="virtual"` on the master's channel) and advances a `RigPlant` for
all axes in lock-step: on every SYNC it (1) applies the set-points received in SYNC RPDOs and runs
each drive's state machine and mode, (2) hands one `AxisCommand` per axis to the plant and advances
it one SYNC period (0x60C2 of the first drive), (3) reads the plant's feedback into the dictionaries,
checks following error and software limits, and sends the TPDOs. Same input, same output: the
emulated rig is deterministic.

Built on canopen's `LocalNode` (SDO server, NMT slave, heartbeat producer, EMCY producer) and adds
what LocalNode lacks (hardware-notes.md): a boot-up message and PRE-OPERATIONAL after an NMT reset,
RPDO data written into the dictionary, SYNC handling, PDO mappings re-read when the master writes
them over SDO (with CiA 301's mapping rules), NMT state enforcement (PDOs only in OPERATIONAL, no
SDO or EMCY in STOPPED), a heartbeat consumer (0x1016), RPDO deadline monitoring (0x1400:05 event
timer) and the CiA 402 state machine (`cia402.Cia402StateMachine`) with faults, EMCY and quick stop.

Modes: CSP (8), CSV (9), CST (10) as the cyclic modes; PPM (1) with a trapezoidal profile
(0x6081/0x6083/0x6084, new set-point bit 4, relative bit 6, halt bit 8; a new set-point replaces
the running one at once), PVM (3) ramping to 0x60FF, HMM (6) with methods 35/37 (actual position
becomes the home offset 0x607C). All six appear in 0x6061.

Faults (EMCY 0x80+id: U16 code, U8 error register, 5 zero bytes; 0x603F; 0x1001; 0x1003):
following error 0x8611 (|0x607A - 0x6064| > 0x6065 in CSP, or profile demand in PPM), software
position limit 0x8A82 (demand or actual outside 0x607D), RPDO timeout 0x8250, heartbeat consumer
loss 0x8130, PDO length error 0x8210, plus `inject_fault(code)`. Connection faults (0x8130, 0x8250)
react as 0x6007 says: 0 no action (EMCY and 0x603F only), 1 or 2 power off at once, 3 quick-stop
ramp; they then end in FAULT (that the EPOS4 ends in FAULT for 2 and 3 is an assumption).
Following error and limit faults ramp down with 0x6085; others switch the power stage off.
A fault reset (0 -> 1 edge of controlword bit 7) clears the fault and sends EMCY 0x0000.

After an NMT reset node the dictionary returns to its defaults, the state machine runs transitions
0 and 1 again, and the position counter restarts at 0 (as an encoder counter re-initialised at boot;
unverified for the EPOS4). A reset communication only restores 0x1000..0x1FFF.

Clocks: the plant and SYNC-counted times advance one SYNC period per SYNC; heartbeat timing is
wall-clock (heartbeats are sent by wall-clock timers); RPDO deadlines use the wall clock by default
(`rpdo_timeout_clock="wall"`, as a real drive) or SYNC time (`"sync"`: deterministic, and a paused
lock-step simulation does not time out). `heartbeat_clock="sync"` makes the heartbeat deterministic too:
each drive then produces its heartbeat (0x1017) from the SYNC handler every 0x1017 ms of SYNC time
(instead of canopen's wall-clock timer) and its consumer (0x1016) measures SYNC time; heartbeats and event
TPDOs of a SYNC are sent before its SYNC TPDOs, and an event TPDO's inhibit time (0x1800:03) is counted in
SYNC time. TPDO values are those at the end of the period that the
SYNC started, i.e. what `Backend.read()` should return after one control period.
"""

from __future__ import annotations

import functools
import logging
import math
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import can
import canopen
from canopen import LocalNode
from canopen.objectdictionary.datatypes import INTEGER_TYPES, SIGNED_TYPES
from canopen.sdo import SdoAbortedError

from .canbus import DirectVirtualBus, FastVirtualBus
from .cia402 import (
    CW_HALT,
    CW_NEW_SETPOINT,
    CW_RELATIVE,
    QUICK_STOP_OPTIONS,
    SW_INTERNAL_LIMIT,
    SW_OP_MODE_12,
    SW_OP_MODE_13,
    SW_REMOTE,
    SW_TARGET_REACHED,
    Cia402StateMachine,
    DriveState,
    Transition,
)
from .epos4_od import EPOS4_MODES, PDO_NOT_VALID, build_epos4_od, error_register_bits
from .plant import DISABLED, AxisCommand, AxisFeedback, ControlKind, IdealServoPlant, RigPlant

logger = logging.getLogger(__name__)

# SDO abort codes (CiA 301)
ABORT_VALUE_RANGE = 0x06090030
ABORT_CANNOT_MAP = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_PARAM_INCOMPATIBLE = 0x06040043
ABORT_SUBINDEX0_NOT_ZERO = 0x06010003  # EPOS4: "subindex 0 must be 0 for write access"
ABORT_DEVICE_STATE = 0x08000022

FAULT_FOLLOWING_ERROR = 0x8611
FAULT_SOFTWARE_LIMIT = 0x8A82
FAULT_RPDO_TIMEOUT = 0x8250
FAULT_HEARTBEAT = 0x8130
FAULT_PDO_LENGTH = 0x8210
CONNECTION_FAULTS = frozenset({FAULT_HEARTBEAT, FAULT_RPDO_TIMEOUT, 0x81FD})
RAMP_FAULTS = frozenset({FAULT_FOLLOWING_ERROR, FAULT_SOFTWARE_LIMIT})

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_INT16_MIN, _INT16_MAX = -(2**15), 2**15 - 1

OPERATIONAL = "OPERATIONAL"
PRE_OPERATIONAL = "PRE-OPERATIONAL"
STOPPED = "STOPPED"

RpdoClock = Literal["wall", "sync"]

# the objects the SYNC handler writes each period, with the range of the values it writes (clipped)
_PUBLISH_RANGES = tuple((k, _INT32_MIN, _INT32_MAX) for k in ((0x6064, 0), (0x606C, 0), (0x30D1, 1), (0x30D1, 2),
                                                            (0x30D0, 0))) + \
    tuple((k, _INT16_MIN, _INT16_MAX) for k in ((0x30D2, 1), (0x6077, 0)))
_PUBLISH_KEYS = tuple(k for k, _, _ in _PUBLISH_RANGES)
_MOTION_RANGES = (((0x6062, 0), _INT32_MIN, _INT32_MAX), ((0x60F4, 0), _INT32_MIN, _INT32_MAX))
_MOTION_KEYS = tuple(k for k, _, _ in _MOTION_RANGES)
_STATUSWORD_RANGE = (((0x6041, 0), 0, 0xFFFF),)
_MODE_DISPLAY, _TARGET_POSITION, _FE_WINDOW = (0x6061, 0), (0x607A, 0), (0x6065, 0)
_LIMIT_MIN, _LIMIT_MAX = (0x607D, 1), (0x607D, 2)


@dataclass(frozen=True)
class PdoConfig:
    """One PDO as the emulator currently understands its communication and mapping parameters."""

    number: int  # 1..4
    cob_id: int
    valid: bool
    transmission_type: int
    event_timer_ms: int
    entries: tuple[tuple[int, int, int], ...]  # (index, subindex, bits)

    @functools.cached_property
    def n_bytes(self) -> int:  # cached: checked for every RPDO received (the dataclass is frozen)
        return sum(bits for _, _, bits in self.entries) // 8


def _clip(value: float, lo: int, hi: int) -> int:
    v = round(value)
    return int(lo if v < lo else hi if v > hi else v)


class _EmulatorNetwork(canopen.Network):
    """The emulator's canopen `Network`: on one of our virtual buses a data frame goes out through
    `FastVirtualBus.send_frame` (the receivers get the same frames, without a sender-side Message that
    nobody keeps: two or three frames per SYNC)."""

    _fast_bus: object = None  # the last bus found to be a FastVirtualBus (isinstance on an ABC is slow)

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        bus = self.bus
        if bus is not None and bus is not self._fast_bus and isinstance(bus, FastVirtualBus):
            self._fast_bus = bus
        if bus is not None and bus is self._fast_bus and not remote and type(data) in (bytes, bytearray):
            with self.send_lock:
                bus.send_frame(can_id, data)  # type: ignore[union-attr]
            self.check()
        else:
            super().send_message(can_id, data, remote)


class _EmulatedLocalNode(LocalNode):
    """LocalNode with a post-write hook and an SDO server gated by the emulator (NMT STOPPED, lock)."""

    def __init__(self, node_id: int, od: canopen.ObjectDictionary, owner: Epos4DriveEmulator) -> None:
        super().__init__(node_id, od)
        self._owner = owner

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        super().set_data(index, subindex, data, check_writable=check_writable)
        self._owner._on_written(index, subindex)

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        owner = self._owner
        if owner._dirty:  # values the SYNC handler updated are encoded when something reads the store
            with owner._lock:
                owner._flush_store()
        return super().get_data(index, subindex, check_readable=check_readable)

    def associate_network(self, network: canopen.Network) -> None:
        super().associate_network(network)
        network.unsubscribe(self.sdo.rx_cobid, self.sdo.on_request)
        network.subscribe(self.sdo.rx_cobid, self._on_sdo_request)

    def remove_network(self) -> None:
        if self.has_network():
            self.network.unsubscribe(self.sdo.rx_cobid, self._on_sdo_request)
            self.network.subscribe(self.sdo.rx_cobid, self.sdo.on_request)
        super().remove_network()

    def _on_sdo_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._owner._lock:
            if self.nmt.state == STOPPED or self.nmt.state == "INITIALISING":
                return  # CiA 301: no SDO in STOPPED
            self.sdo.on_request(can_id, data, timestamp)


@dataclass
class _ProfileState:
    """PPM/PVM profile generator state (drive coordinates: increments, inc/s)."""

    demand_inc: float = 0.0
    velocity_inc_s: float = 0.0
    target_inc: float = 0.0
    target_velocity_inc_s: float = 0.0
    active: bool = False


@dataclass
class _Consumer:
    producer_id: int
    time_ms: int
    last_seen: float | None = None
    last_seen_sync: int | None = None


@dataclass
class _RpdoWatch:
    armed: bool = False
    last_wall: float = 0.0
    last_sync: int = 0


@dataclass
class _FaultInfo:
    code: int
    reaction: Literal["ramp", "off"]


class Epos4DriveEmulator:
    """One emulated EPOS4 (node `node_id`) on an `Epos4RigEmulator`; axis `axis` of the rig's plant.

    Read-only views for tests and demos: `state`, `statusword`, `nmt_state`, `transitions`,
    `fault_code`, `rpdo_configs()`, `tpdo_configs()`, `value(index, subindex)`.
    """

    def __init__(self, rig: Epos4RigEmulator, node_id: int, axis: int, **od_kwargs: int) -> None:
        self.rig = rig
        self.node_id = node_id
        self.axis = axis
        self._lock = rig._lock
        self.od = build_epos4_od(node_id, **od_kwargs)
        self._obj_cache: dict[tuple[int, int], object] = {}
        self._vals: dict[tuple[int, int], int | str] = {}
        self._dirty: set[tuple[int, int]] = set()  # keys of _vals not yet packed into the data store
        self._packers: dict[tuple[int, int], object] = {}
        self._tpdo_codecs: dict[int, tuple[struct.Struct, tuple[tuple[int, int], ...]] | None] = {}
        self._rpdo_codecs: dict[int, tuple[struct.Struct, tuple[tuple[int, int, int, int], ...]] | None] = {}
        self.node = _EmulatedLocalNode(node_id, self.od, self)
        # whether the objects written every SYNC take `_set`'s fast path (`_plain`: the dictionary's types and
        # limits, fixed once it is built)
        self._publish_plain = self._plain(_PUBLISH_RANGES)
        self._motion_plain = self._plain(_MOTION_RANGES)
        self._statusword_plain = self._plain(_STATUSWORD_RANGE)
        self.node.add_write_callback(self._validate_write)
        self.sm = Cia402StateMachine(quick_stop_option=6)
        self._cw = 0
        self._rpdos: list[PdoConfig] = []
        self._tpdos: list[PdoConfig] = []
        self._event_tpdos: list[PdoConfig] = []
        self._sync_tpdos: list[PdoConfig] = []
        self._subscribed_rpdo: dict[int, object] = {}
        self._subscribed_hb: dict[int, object] = {}
        self._pending: dict[int, bytes] = {}
        self._rpdo_watch: dict[int, _RpdoWatch] = {}
        self._consumers: list[_Consumer] = []
        self._last_tpdo_data: dict[int, bytes] = {}
        self._fault: _FaultInfo | None = None
        self._ramp_rpm = 0.0
        self._hold_inc = 0.0  # plant coordinates
        self._offset_inc = 0.0  # plant position - reported position
        self._profile = _ProfileState()
        self._ppm_ack = False
        self._homing_attained = False
        self._homing_error = False
        self._limit_active = False
        self._following_error_flag = False
        self._last_feedback = AxisFeedback(0.0, 0.0, 0.0)
        self._csp_command: AxisCommand | None = None  # the last CSP command (reused while the target holds)
        self._qs_holding = False
        self._booted = False
        #: False stops this drive's heartbeat producer (fault injection: a drive whose CANopen stack hangs)
        self.heartbeat_enabled = True
        self._event_last_sent: dict[int, float] = {}

    # ------------------------------------------------------------------ dictionary helpers
    def _obj(self, index: int, subindex: int):  # noqa: ANN202 - canopen ODVariable
        # cached: the SYNC handler looks objects up ~40 times per drive and cycle; LocalNode._find_object
        # was two thirds of the emulator's time (the emulator installs no read callbacks, so the stored
        # data or the default is the value, exactly as LocalNode.get_data returns it)
        key = (index, subindex)
        obj = self._obj_cache.get(key)
        if obj is None:
            obj = self._obj_cache[key] = self.node._find_object(index, subindex)
        return obj

    def value(self, index: int, subindex: int = 0) -> int | str:
        """Current value of an object (decoded)."""
        # Decoded values are cached (the SYNC handler reads ~40 per drive and cycle) and the per-SYNC
        # values live only here until something reads the data store (`_flush_store`, called by
        # `_EmulatedLocalNode.get_data`, i.e. before every SDO upload): every write goes through `_set`,
        # `_store_raw`, `_on_written` (SDO download) or `_reset`, which keep the cache equal to what
        # decoding the stored bytes (or the default) gives.
        key = (index, subindex)
        v = self._vals.get(key)
        if v is None:
            obj = self._obj(index, subindex)
            raw = self.node.data_store.get(index, {}).get(subindex)
            v = obj.decode_raw(self.node.get_data(index, subindex) if raw is None else raw)
            self._vals[key] = v
        return v

    def _packer(self, key: tuple[int, int]):  # noqa: ANN202 - (struct, od min, od max, type min, type max) or None
        p = self._packers.get(key, False)
        if p is False:
            obj = self._obj(*key)
            st = obj.STRUCT_TYPES.get(obj.data_type)
            p = None
            if st is not None and obj.data_type in INTEGER_TYPES:
                bits = st.size * 8
                lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if obj.data_type in SIGNED_TYPES \
                    else (0, (1 << bits) - 1)
                p = (st, obj.min, obj.max, lo, hi)
            self._packers[key] = p
        return p

    def _set(self, index: int, subindex: int, value: int) -> None:
        self._set_ints(((index, subindex), value))

    def _set_ints(self, *items: tuple[tuple[int, int], int]) -> None:
        """`_set` for each ((index, subindex), value) in turn (one call for the values of one SYNC step)."""
        packers, vals, dirty = self._packers, self._vals, self._dirty
        for key, value in items:
            p = packers.get(key, False)
            if p is False:
                p = self._packer(key)
            if p is None:
                self._store_raw(key[0], key[1], self._obj(*key).encode_raw(value))
                continue
            # ODVariable.encode_raw for an integer, deferred: the value is packed into the data store when
            # the store is read (20 writes per drive and SYNC, almost never read over SDO)
            _st, od_lo, od_hi, lo, hi = p
            value = int(value)
            if (od_lo is not None and value < od_lo) or (od_hi is not None and value > od_hi):
                logger.warning("Value %d of 0x%04X:%02X is outside [%s, %s]", value, key[0], key[1], od_lo, od_hi)
            if not lo <= value <= hi:
                raise ValueError(f"Value {value} does not fit 0x{key[0]:04X}:{key[1]:02X}")
            vals[key] = value
            dirty.add(key)

    def _flush_store(self) -> None:
        """Pack the values `_set` deferred into the data store (under the lock)."""
        store = self.node.data_store
        vals = self._vals
        for key in self._dirty:
            raw = self._packers[key][0].pack(vals[key])  # type: ignore[index]
            sub = store.get(key[0])
            if sub is None:
                sub = store[key[0]] = {}
            sub[key[1]] = raw
        self._dirty.clear()

    def _store_raw(self, index: int, subindex: int, raw: bytes) -> None:
        """Store bytes (an RPDO field, as they came); the value is decoded when read."""
        self.node.data_store.setdefault(index, {})[subindex] = raw
        key = (index, subindex)
        self._vals.pop(key, None)
        self._dirty.discard(key)

    @property
    def state(self) -> DriveState:
        return self.sm.state

    @property
    def statusword(self) -> int:
        return int(self.value(0x6041))

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def transitions(self) -> list[Transition]:
        return list(self.sm.history)

    @property
    def fault_code(self) -> int:
        return int(self.value(0x603F))

    def rpdo_configs(self) -> list[PdoConfig]:
        with self._lock:
            return list(self._rpdos)

    def tpdo_configs(self) -> list[PdoConfig]:
        with self._lock:
            return list(self._tpdos)

    @property
    def increments_per_rev(self) -> int:
        return int(self.value(0x3000, 5))

    def _rpm_to_inc_s(self, rpm: float) -> float:
        return rpm * self.increments_per_rev / 60.0

    def _inc_s_to_rpm(self, v: float) -> float:
        return v * 60.0 / self.increments_per_rev

    def sync_period_s(self) -> float:
        """Interpolation period 0x60C2: value x 10^index s."""
        return int(self.value(0x60C2, 1)) * 10.0 ** int(self.value(0x60C2, 2))

    # ------------------------------------------------------------------ boot / NMT
    def _attach(self, network: canopen.Network) -> None:
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)

    def _detach(self, network: canopen.Network) -> None:
        self.node.nmt.stop_heartbeat()
        for cob, cb in list(self._subscribed_rpdo.items()) + list(self._subscribed_hb.items()):
            network.unsubscribe(cob, cb)
        self._subscribed_rpdo.clear()
        self._subscribed_hb.clear()
        network.unsubscribe(0, self._on_nmt)

    def _reset(self, application: bool) -> None:
        self.node.nmt.stop_heartbeat()
        self._flush_store()
        self._vals.clear()
        if application:
            self.node.data_store.clear()
            self.sm.power_on()
            self._cw = 0
            self._fault = None
            self._ramp_rpm = 0.0
            self._profile = _ProfileState()
            self._ppm_ack = self._homing_attained = self._homing_error = False
            # The encoder counter restarts at 0 at boot.
            self._offset_inc = self._last_feedback.position_inc
            self._hold_inc = self._last_feedback.position_inc
        else:
            for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
                del self.node.data_store[index]
        self.sm.quick_stop_option = int(self.value(0x605A))
        self._pending.clear()
        self._last_tpdo_data.clear()
        self._rebuild_pdos()
        self._rebuild_consumers()
        self._publish_values(self._last_feedback)
        self._update_statusword()
        # Boot-up message (0x700+id, one byte 0x00), then PRE-OPERATIONAL with the heartbeat started.
        self.node.nmt.send_command(0x81)
        self.node.nmt.send_command(0x80)
        if self.rig.heartbeat_clock == "sync":
            self.node.nmt.stop_heartbeat()
        self._event_last_sent.clear()
        self._booted = True

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2:
            return
        cmd, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        with self._lock:
            if cmd == 0x81:
                self._reset(application=True)
            elif cmd == 0x82:
                self._reset(application=False)
            elif cmd == 0x01:
                for w in self._rpdo_watch.values():
                    w.armed = False
            if self.nmt_state != OPERATIONAL:
                self._pending.clear()

    # ------------------------------------------------------------------ PDO configuration
    def _read_pdo(self, com_index: int, map_index: int, number: int) -> PdoConfig:
        cob = int(self.value(com_index, 1))
        entries = []
        for s in range(1, int(self.value(map_index, 0)) + 1):
            e = int(self.value(map_index, s))
            entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
        event_timer = int(self.value(com_index, 5))
        return PdoConfig(number, cob & 0x7FF, not cob & PDO_NOT_VALID, int(self.value(com_index, 2)),
                         event_timer, tuple(entries))

    def _rebuild_pdos(self) -> None:
        network = self.rig.network
        self._rpdos = [self._read_pdo(0x1400 + n, 0x1600 + n, n + 1) for n in range(4)]
        self._tpdos = [self._read_pdo(0x1800 + n, 0x1A00 + n, n + 1) for n in range(4)]
        # the valid TPDOs the SYNC handler looks at, in number order (sorted out here, not every SYNC)
        self._event_tpdos = [c for c in self._tpdos if c.valid and c.transmission_type in (254, 255)]
        self._sync_tpdos = [c for c in self._tpdos if c.valid and (1 <= c.transmission_type <= 240
                                                                  or c.transmission_type == 0)]
        self._tpdo_codecs.clear()
        self._rpdo_codecs.clear()
        for cob, cb in self._subscribed_rpdo.items():
            network.unsubscribe(cob, cb)
        self._subscribed_rpdo.clear()
        for cfg in self._rpdos:
            if cfg.valid:
                def cb(can_id: int, data: bytearray, ts: float, _n: int = cfg.number) -> None:
                    self._on_rpdo(_n, data)
                network.subscribe(cfg.cob_id, cb)
                self._subscribed_rpdo[cfg.cob_id] = cb
        self._rpdo_watch = {c.number: _RpdoWatch() for c in self._rpdos if c.valid and c.event_timer_ms > 0}

    def _rebuild_consumers(self) -> None:
        network = self.rig.network
        for cob, cb in self._subscribed_hb.items():
            network.unsubscribe(cob, cb)
        self._subscribed_hb.clear()
        self._consumers = []
        for s in range(1, int(self.value(0x1016, 0)) + 1):
            entry = int(self.value(0x1016, s))
            producer, ms = (entry >> 16) & 0x7F, entry & 0xFFFF
            if producer and ms:
                consumer = _Consumer(producer, ms)
                self._consumers.append(consumer)

                def cb(can_id: int, data: bytearray, ts: float, _c: _Consumer = consumer) -> None:
                    with self._lock:
                        _c.last_seen = time.monotonic()
                        _c.last_seen_sync = self.rig.sync_count
                network.subscribe(0x700 + producer, cb)
                self._subscribed_hb[0x700 + producer] = cb

    def _pdo_numbers(self, index: int) -> tuple[str, int, bool] | None:
        """('rpdo'|'tpdo', number, is_mapping) for a PDO parameter index, else None."""
        for base, kind, mapping in ((0x1400, "rpdo", False), (0x1600, "rpdo", True),
                                    (0x1800, "tpdo", False), (0x1A00, "tpdo", True)):
            if base <= index < base + 4:
                return kind, index - base + 1, mapping
        return None

    def _check_map_entry(self, kind: str, entry: int) -> int:
        """Bits of a mapping entry; raises SdoAbortedError if it cannot be mapped."""
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            obj = self.node._find_object(index, sub)
        except SdoAbortedError:
            raise SdoAbortedError(ABORT_CANNOT_MAP) from None
        if not obj.pdo_mappable or bits != len(obj):
            raise SdoAbortedError(ABORT_CANNOT_MAP)
        if (kind == "rpdo" and not obj.writable) or (kind == "tpdo" and not obj.readable):
            raise SdoAbortedError(ABORT_CANNOT_MAP)
        return bits

    def _validate_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        """LocalNode write callback, before the value is stored: raise SdoAbortedError to refuse."""
        pdo = self._pdo_numbers(index)
        value_u32 = int.from_bytes(bytes(data[:4]).ljust(4, b"\0"), "little")
        if pdo is not None:
            kind, number, is_mapping = pdo
            com = (0x1400 if kind == "rpdo" else 0x1800) + number - 1
            currently_valid = not int(self.value(com, 1)) & PDO_NOT_VALID
            if is_mapping:
                if currently_valid:
                    raise SdoAbortedError(ABORT_DEVICE_STATE)
                if subindex == 0:
                    n = data[0]
                    if n > 8:
                        raise SdoAbortedError(ABORT_VALUE_RANGE)
                    total = sum(self._check_map_entry(kind, int(self.value(index, s))) for s in range(1, n + 1))
                    if total > 64:
                        raise SdoAbortedError(ABORT_PDO_LENGTH)
                else:
                    if int(self.value(index, 0)) != 0:
                        raise SdoAbortedError(ABORT_SUBINDEX0_NOT_ZERO)
                    if value_u32:
                        self._check_map_entry(kind, value_u32)
            elif subindex == 1:
                old = int(self.value(com, 1))
                becomes_valid = not value_u32 & PDO_NOT_VALID
                if currently_valid and becomes_valid and (value_u32 & 0x7FF) != (old & 0x7FF):
                    raise SdoAbortedError(ABORT_VALUE_RANGE)  # COB-ID change while valid
            elif subindex == 2:
                tt = data[0]
                allowed = set(range(0, 241)) | {254, 255}
                if tt not in allowed:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
            return
        if index == 0x6060:
            mode = struct.unpack("<b", bytes(data[:1]))[0]
            if mode not in EPOS4_MODES:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x605A:
            if struct.unpack("<h", bytes(data[:2]))[0] not in QUICK_STOP_OPTIONS:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x6007:
            if not -3 <= struct.unpack("<h", bytes(data[:2]))[0] <= 3:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x60C2:
            if subindex == 1 and data[0] == 0:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            if subindex == 2 and struct.unpack("<b", bytes(data[:1]))[0] not in (-6, -5, -4, -3):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x1003 and subindex == 0 and data[0] != 0:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x607D:
            lo = int(self.value(0x607D, 1)) if subindex == 2 else struct.unpack("<i", bytes(data[:4]))[0]
            hi = int(self.value(0x607D, 2)) if subindex == 1 else struct.unpack("<i", bytes(data[:4]))[0]
            if subindex in (1, 2) and lo > hi:
                raise SdoAbortedError(ABORT_PARAM_INCOMPATIBLE)

    def _on_written(self, index: int, subindex: int) -> None:
        """After a value was stored by SDO (or any `set_data`)."""
        self._vals.pop((index, subindex), None)
        self._dirty.discard((index, subindex))
        if self._pdo_numbers(index) is not None:
            self._rebuild_pdos()
        elif index == 0x1016:
            self._rebuild_consumers()
        elif index == 0x1017 and self.rig.heartbeat_clock == "sync":
            self.node.nmt.stop_heartbeat()  # produced from the SYNC handler instead
        elif index == 0x1003:
            for s in range(1, 9):
                self._set(0x1003, s, 0)
        elif index == 0x605A:
            self.sm.quick_stop_option = int(self.value(0x605A))
        elif index == 0x6060:
            self._mode_written()
        elif index == 0x6040:
            self._apply_controlword(int(self.value(0x6040)))
            self._update_statusword()
            self._send_event_tpdos()

    # ------------------------------------------------------------------ RPDO reception
    def _on_rpdo(self, number: int, data: bytearray) -> None:
        with self._lock:
            if self.nmt_state != OPERATIONAL:
                return  # CiA 301: PDOs only in OPERATIONAL
            cfg = self._rpdos[number - 1]
            if len(data) < cfg.n_bytes:
                self._raise_fault(FAULT_PDO_LENGTH)
                return
            watch = self._rpdo_watch.get(number)
            if watch is not None:
                # SYNC time of reception = the SYNC that follows it (lock-step: the very next frame)
                watch.armed, watch.last_wall, watch.last_sync = True, time.monotonic(), self.rig.sync_count + 1
            if cfg.transmission_type <= 240:
                self._pending[number] = bytes(data)  # applied at the next SYNC
            else:
                self._write_rpdo(cfg, bytes(data))
                self._update_statusword()
                self._send_event_tpdos()

    def _rpdo_codec(self, cfg: PdoConfig) -> tuple[struct.Struct, tuple[tuple[int, int, int, int], ...]] | None:
        """A struct unpacking the RPDO's entries as their objects decode (`ODVariable.decode_raw`), and per
        entry (index, subindex, first byte, end byte), if all are whole integers of their mapped size."""
        codec = self._rpdo_codecs.get(cfg.number, False)
        if codec is False:
            try:
                codec = self._pdo_struct(cfg)
            except SdoAbortedError:  # an object the dictionary lacks: `_write_rpdo`'s general path
                codec = None
            self._rpdo_codecs[cfg.number] = codec
        return codec  # type: ignore[return-value]

    def _pdo_struct(self, cfg: PdoConfig) -> tuple[struct.Struct, tuple[tuple[int, int, int, int], ...]] | None:
        """One struct for a PDO's mapped entries and, per entry, (index, subindex, first byte, end byte), if
        every entry is a whole integer of its mapped size (else None); raises SdoAbortedError for an object
        the dictionary lacks."""
        fmt, fields, offset = "<", [], 0
        for index, sub, bits in cfg.entries:
            p = self._packer((index, sub))
            if p is None or p[0].size * 8 != bits:
                return None
            fmt += p[0].format.lstrip("<")
            fields.append((index, sub, offset, offset + bits // 8))
            offset += bits // 8
        return struct.Struct(fmt), tuple(fields)

    def _write_rpdo(self, cfg: PdoConfig, data: bytes) -> None:
        offset = 0
        cw = None
        mode_written = False
        codec = self._rpdo_codec(cfg)
        if codec is not None and len(data) >= codec[0].size:
            # what `_store_raw` per entry and a later `value()` decode give, in one unpack (every SYNC): the
            # bytes go to the data store as they came and the decoded values straight into the cache
            st, fields = codec
            store, vals, dirty = self.node.data_store, self._vals, self._dirty
            for (index, sub, start, end), v in zip(fields, st.unpack_from(data), strict=True):
                entries = store.get(index)
                if entries is None:
                    entries = store[index] = {}
                entries[sub] = data[start:end]
                vals[index, sub] = v
                dirty.discard((index, sub))
                if index == 0x6040:
                    cw = v
                elif index == 0x6060:
                    mode_written = True
        else:
            for index, sub, bits in cfg.entries:
                n = bits // 8
                self._store_raw(index, sub, data[offset:offset + n])
                offset += n
                if index == 0x6040:
                    cw = int(self.value(0x6040))
                elif index == 0x6060:
                    mode_written = True
        if mode_written:
            mode = int(self.value(0x6060))
            if mode not in EPOS4_MODES:
                self._set(0x6060, 0, int(self.value(0x6061)))
            self._mode_written()
        if cw is not None:
            self._apply_controlword(cw)

    # ------------------------------------------------------------------ state machine and modes
    def _mode_written(self) -> None:
        mode = int(self.value(0x6060))
        if mode != int(self.value(0x6061)):
            self._set(0x6061, 0, mode)
            self._hold_inc = self._last_feedback.position_inc
            self._profile = _ProfileState(demand_inc=self._last_feedback.position_inc - self._offset_inc)
            self._ppm_ack = self._homing_attained = self._homing_error = False

    def _apply_controlword(self, cw: int) -> None:
        prev = self._cw
        self._cw = cw
        for t in self.sm.controlword(cw):
            self._on_transition(t)
        if self.sm.state is DriveState.OPERATION_ENABLED:
            rising = bool(cw & CW_NEW_SETPOINT) and not prev & CW_NEW_SETPOINT
            mode = int(v if (v := self._vals.get(_MODE_DISPLAY)) is not None else self.value(0x6061))
            if mode == 1:
                if rising:
                    target = int(self.value(0x607A))
                    base = self._profile.target_inc if cw & CW_RELATIVE else 0.0
                    self._profile.target_inc = base + target
                    self._profile.active = True
                    self._ppm_ack = True
                if not cw & CW_NEW_SETPOINT:
                    self._ppm_ack = False
            elif mode == 6 and rising:
                self._start_homing()

    def _start_homing(self) -> None:
        method = int(self.value(0x6098))
        if method in (35, 37):
            home = int(self.value(0x607C))
            self._offset_inc = self._last_feedback.position_inc - home
            self._hold_inc = self._last_feedback.position_inc
            self._homing_attained, self._homing_error = True, False
        else:
            self._homing_attained, self._homing_error = False, True

    def _on_transition(self, t: Transition) -> None:
        logger.debug("node %d: transition %d %s -> %s", self.node_id, t.number, t.source.value, t.target.value)
        if t.target is DriveState.OPERATION_ENABLED:
            self._hold_inc = self._last_feedback.position_inc
            self._profile = _ProfileState(demand_inc=self._last_feedback.position_inc - self._offset_inc,
                                          target_inc=self._last_feedback.position_inc - self._offset_inc)
        elif t.target is DriveState.QUICK_STOP_ACTIVE:
            self._ramp_rpm = self._last_feedback.velocity_rpm
            self._qs_holding = False
        elif t.number == 15:
            self._clear_fault()

    def _clear_fault(self) -> None:
        self._fault = None
        self._limit_active = False
        self._set(0x603F, 0, 0)
        self._set(0x1001, 0, 0)
        for w in self._rpdo_watch.values():
            w.armed = False
        for c in self._consumers:
            c.last_seen = None
            c.last_seen_sync = None
        if self.nmt_state in (OPERATIONAL, PRE_OPERATIONAL):
            self.node.emcy.reset()

    def inject_fault(self, code: int, reaction: Literal["ramp", "off"] | None = None) -> None:
        """Raise an EPOS4 error `code` (U16) now, as if the drive detected it."""
        if not isinstance(code, int) or not 0 < code <= 0xFFFF:
            raise ValueError(f"code must be a nonzero U16 int, got {code!r}")
        if reaction not in (None, "ramp", "off"):
            raise ValueError(f"reaction must be None, 'ramp' or 'off', got {reaction!r}")
        with self._lock:
            self._raise_fault(code, reaction)
            self._update_statusword()
            self._send_event_tpdos()

    def _raise_fault(self, code: int, reaction: Literal["ramp", "off"] | None = None) -> None:
        if self.sm.state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT):
            return
        if reaction is None:
            if code in CONNECTION_FAULTS:
                option = int(self.value(0x6007))
                if option == 0:
                    self._record_error(code)
                    return
                reaction = "ramp" if option == 3 else "off"
            else:
                reaction = "ramp" if code in RAMP_FAULTS else "off"
        if not self.sm.power_stage_on:
            reaction = "off"
        if self.sm.state is not DriveState.QUICK_STOP_ACTIVE:
            self._ramp_rpm = self._last_feedback.velocity_rpm
        self.sm.fault()
        self._fault = _FaultInfo(code, reaction)
        self._record_error(code)
        logger.info("node %d: fault 0x%04X (%s reaction)", self.node_id, code, reaction)

    def _record_error(self, code: int) -> None:
        register = error_register_bits(code)
        self._set(0x603F, 0, code)
        self._set(0x1001, 0, register)
        n = int(self.value(0x1003, 0))
        history = [int(self.value(0x1003, s)) for s in range(1, 9)]
        history = [code, *history[:7]]
        for s, v in enumerate(history, start=1):
            self._set(0x1003, s, v)
        self._set(0x1003, 0, min(n + 1, 8))
        if self.nmt_state in (OPERATIONAL, PRE_OPERATIONAL):
            self.node.emcy.send(code, register, bytes(5))

    # ------------------------------------------------------------------ per-SYNC steps
    def _sync_latch(self, period_s: float) -> AxisCommand:
        """SYNC phase 1: apply latched RPDOs, check deadlines, finish reactions; return the command."""
        if self.nmt_state == OPERATIONAL:
            for number in sorted(self._pending):
                self._write_rpdo(self._rpdos[number - 1], self._pending[number])
            self._pending.clear()
            if self.rig.rpdo_timeout_clock == "sync":
                for number, w in self._rpdo_watch.items():
                    timer_s = self._rpdos[number - 1].event_timer_ms / 1000.0
                    if w.armed and (self.rig.sync_count - w.last_sync) * period_s > timer_s + 1e-12:
                        w.armed = False
                        self._raise_fault(FAULT_RPDO_TIMEOUT)
        return self._command(period_s)

    def _ramp(self, decel_rpm_s: float, period_s: float) -> float:
        step = decel_rpm_s * period_s
        v = self._ramp_rpm
        self._ramp_rpm = 0.0 if abs(v) <= step else v - math.copysign(step, v)
        return self._ramp_rpm

    def _command(self, period_s: float) -> AxisCommand:
        state = self.sm.state
        fb = self._last_feedback
        if state is DriveState.FAULT_REACTION_ACTIVE:
            assert self._fault is not None
            if self._fault.reaction == "off" or self._ramp_rpm == 0.0:
                self.sm.fault_reaction_done()
                return DISABLED
            return AxisCommand(ControlKind.VELOCITY, velocity_rpm=self._ramp(float(self.value(0x6085)), period_s))
        if state is DriveState.QUICK_STOP_ACTIVE:
            option = self.sm.quick_stop_option
            if option == 0:
                return DISABLED
            if self._ramp_rpm == 0.0:
                if self.sm.quick_stop_done():
                    return DISABLED
                if not self._qs_holding:  # standstill reached: hold where the ramp ended
                    self._qs_holding = True
                    self._hold_inc = fb.position_inc
                return AxisCommand(ControlKind.POSITION, position_inc=self._hold_inc)
            decel = float(self.value(0x6084 if option in (1, 5) else 0x6085))
            return AxisCommand(ControlKind.VELOCITY, velocity_rpm=self._ramp(decel, period_s))
        if state is not DriveState.OPERATION_ENABLED:
            return DISABLED
        vals = self._vals  # `value()` inline where the value is cached (the SYNC handler's reads)
        mode = int(v if (v := vals.get(_MODE_DISPLAY)) is not None else self.value(0x6061))
        if mode == 8:
            target = int(v if (v := vals.get(_TARGET_POSITION)) is not None else self.value(0x607A))
            position = target + self._offset_inc
            last = self._csp_command
            if last is None or last.position_inc != position:  # else the same (frozen) command as last SYNC
                last = self._csp_command = AxisCommand(ControlKind.POSITION, position_inc=position)
            return last
        if mode == 9:
            return AxisCommand(ControlKind.VELOCITY, velocity_rpm=float(int(self.value(0x60FF))))
        if mode == 10:
            torque = int(self.value(0x6071)) / 1000.0 * int(self.value(0x6076)) * 1e-6
            return AxisCommand(ControlKind.TORQUE, torque_Nm=torque)
        if mode == 1:
            self._ppm_step(period_s)
            return AxisCommand(ControlKind.POSITION, position_inc=self._profile.demand_inc + self._offset_inc,
                               velocity_rpm=self._inc_s_to_rpm(self._profile.velocity_inc_s))
        if mode == 3:
            return AxisCommand(ControlKind.VELOCITY, velocity_rpm=self._inc_s_to_rpm(self._pvm_step(period_s)))
        return AxisCommand(ControlKind.POSITION, position_inc=self._hold_inc)

    def _ppm_step(self, T: float) -> None:
        """Trapezoidal point-to-point profile, generated online one period at a time.

        The speed rises at 0x6083 up to 0x6081 and is capped by sqrt(2 a_dec d) so that the demand can
        stop at the target with deceleration 0x6084; the last period lands exactly on the target.
        """
        p = self._profile
        if not p.active:
            p.velocity_inc_s = 0.0
            return
        vmax = self._rpm_to_inc_s(float(self.value(0x6081)))
        acc = max(self._rpm_to_inc_s(float(self.value(0x6083))), 1e-9)
        dec = max(self._rpm_to_inc_s(float(self.value(0x6084))), 1e-9)
        v = p.velocity_inc_s
        if self._cw & CW_HALT:
            v_new = 0.0 if abs(v) <= dec * T else v - math.copysign(dec * T, v)
            p.demand_inc += 0.5 * (v + v_new) * T
            p.velocity_inc_s = v_new
            return
        d = p.target_inc - p.demand_inc
        if d == 0.0 and v == 0.0:
            p.active = False
            return
        s = math.copysign(1.0, d) if d != 0.0 else math.copysign(1.0, -v)
        v_along = v * s
        if v_along < 0.0:  # moving away from the target: brake first
            v_new = min(v_along + dec * T, 0.0)
        else:
            v_new = min(vmax, v_along + acc * T, math.sqrt(2.0 * dec * abs(d)))
            v_new = max(v_new, v_along - dec * T, 0.0)
        step = 0.5 * (v_along + v_new) * T
        if v_along >= 0.0 and step >= abs(d):
            p.demand_inc = p.target_inc
            p.velocity_inc_s = 0.0
            p.active = False
            return
        p.demand_inc += s * step
        p.velocity_inc_s = s * v_new

    def _pvm_step(self, T: float) -> float:
        p = self._profile
        target = self._rpm_to_inc_s(float(int(self.value(0x60FF))))
        if self._cw & CW_HALT:
            target = 0.0
        acc = self._rpm_to_inc_s(float(self.value(0x6083)))
        dec = self._rpm_to_inc_s(float(self.value(0x6084)))
        v = p.velocity_inc_s
        rate = acc if abs(target) > abs(v) and target * v >= 0 else dec
        if abs(target - v) <= rate * T:
            v = target
        else:
            v += math.copysign(rate * T, target - v)
        p.velocity_inc_s = v
        p.target_velocity_inc_s = target
        return v

    def _sync_publish(self, fb: AxisFeedback) -> None:
        """SYNC phase 3: store the plant's feedback, check monitors, update the statusword, send TPDOs."""
        self._last_feedback = fb
        self._check_motion_faults(self._publish_values(fb))
        self._update_statusword()
        if self.rig.heartbeat_clock == "sync":
            self._sync_heartbeat()
        if self.nmt_state == OPERATIONAL:  # nothing above changes the NMT state
            self._send_event_tpdos(operational=True)  # first, so a master waiting for the SYNC TPDOs has them all
            count = self.rig.sync_count
            for cfg in self._sync_tpdos:
                tt = cfg.transmission_type
                if 1 <= tt <= 240 and count % tt == 0:
                    self._send_tpdo(cfg)
                elif tt == 0:
                    self._send_tpdo(cfg, only_if_changed=True)

    def _sync_heartbeat(self) -> None:
        """SYNC-clocked heartbeat: producer every 0x1017 ms of SYNC time, consumer timeouts in SYNC time."""
        period_s = self.rig.sync_period_now_s
        producer_ms = int(self.value(0x1017))
        n = self.rig.sync_count
        if producer_ms and self.heartbeat_enabled and self._booted:
            every = max(1, int(round(producer_ms / 1000.0 / period_s)))
            if n % every == 0:
                self.rig.network.send_message(0x700 + self.node_id, bytes([self.node.nmt._state]))
        for c in self._consumers:
            if c.last_seen_sync is not None and (n - c.last_seen_sync) * period_s > c.time_ms / 1000.0 + 1e-12:
                c.last_seen = c.last_seen_sync = None
                self._raise_fault(FAULT_HEARTBEAT)

    def _plain(self, keys_ranges: tuple[tuple[tuple[int, int], int, int], ...]) -> bool:
        """True if every (key, lo, hi) is an integer object without dictionary limits whose type holds
        lo..hi: then `_set` of a value in lo..hi only caches it (no warning, no error is possible)."""
        for key, lo, hi in keys_ranges:
            try:
                p = self._packer(key)
            except SdoAbortedError:
                return False
            if p is None or p[1] is not None or p[2] is not None or not p[3] <= lo <= hi <= p[4]:
                return False
        return True

    def _publish_values(self, fb: AxisFeedback) -> int:
        """Store the feedback in the dictionary; returns the position actual value 0x6064 (increments)."""
        position = _clip(fb.position_inc - self._offset_inc, _INT32_MIN, _INT32_MAX)
        velocity = _clip(fb.velocity_rpm, _INT32_MIN, _INT32_MAX)
        current = _clip(fb.current_mA, _INT32_MIN, _INT32_MAX)
        nominal_mA = max(int(self.value(0x3001, 1)), 1)  # read before the writes below: none of them is 0x3001
        permille = _clip(1000.0 * fb.current_mA / nominal_mA, _INT16_MIN, _INT16_MAX)
        if self._publish_plain:  # what `_set` does for these clipped values (see `_plain`), unchecked (every SYNC)
            vals = self._vals
            vals[0x6064, 0], vals[0x606C, 0] = position, velocity
            vals[0x30D1, 1] = vals[0x30D1, 2] = vals[0x30D0, 0] = current
            vals[0x30D2, 1] = vals[0x6077, 0] = permille
            self._dirty.update(_PUBLISH_KEYS)
        else:
            self._set_ints(((0x6064, 0), position), ((0x606C, 0), velocity), ((0x30D1, 1), current),
                           ((0x30D1, 2), current), ((0x30D0, 0), current), ((0x30D2, 1), permille),
                           ((0x6077, 0), permille))
        return position

    def _position_demand(self) -> int | None:
        """Position demand in drive coordinates while a position mode is active, else None."""
        if self.sm.state is not DriveState.OPERATION_ENABLED:
            return None
        vals = self._vals  # `value()` inline where the value is cached (the SYNC handler's reads)
        mode = int(v if (v := vals.get(_MODE_DISPLAY)) is not None else self.value(0x6061))
        if mode == 8:
            return int(v if (v := vals.get(_TARGET_POSITION)) is not None else self.value(0x607A))
        if mode == 1:
            return int(round(self._profile.demand_inc))
        return None

    def _check_motion_faults(self, actual: int | None = None) -> None:
        """Following error and software limits; `actual`: 0x6064 if the caller just wrote it."""
        if actual is None:
            actual = int(self.value(0x6064))
        demand = self._position_demand()
        fe = 0 if demand is None else demand - actual
        shown = demand if demand is not None else actual
        if self._motion_plain and _INT32_MIN <= shown <= _INT32_MAX:  # `_set` without its checks (see `_plain`)
            vals = self._vals
            vals[0x6062, 0], vals[0x60F4, 0] = shown, _clip(fe, _INT32_MIN, _INT32_MAX)
            self._dirty.update(_MOTION_KEYS)
        else:
            self._set_ints(((0x6062, 0), shown), ((0x60F4, 0), _clip(fe, _INT32_MIN, _INT32_MAX)))
        vals = self._vals  # `value()` inline where the value is cached (the SYNC handler's reads)
        window = int(v if (v := vals.get(_FE_WINDOW)) is not None else self.value(0x6065))
        self._following_error_flag = demand is not None and abs(fe) > window
        if self._following_error_flag and window != 0xFFFFFFFF:
            self._raise_fault(FAULT_FOLLOWING_ERROR)
            return
        lo = int(v if (v := vals.get(_LIMIT_MIN)) is not None else self.value(0x607D, 1))
        hi = int(v if (v := vals.get(_LIMIT_MAX)) is not None else self.value(0x607D, 2))
        if self.sm.state is DriveState.OPERATION_ENABLED:
            outside = not lo <= actual <= hi or (demand is not None and not lo <= demand <= hi)
            self._limit_active = outside
            if outside:
                self._raise_fault(FAULT_SOFTWARE_LIMIT)

    def _update_statusword(self) -> None:
        extra = SW_REMOTE
        state = self.sm.state
        mode = int(v if (v := self._vals.get(_MODE_DISPLAY)) is not None else self.value(0x6061))
        if self._limit_active:
            extra |= SW_INTERNAL_LIMIT
        if state is DriveState.OPERATION_ENABLED:
            if mode in (8, 9, 10):
                extra |= SW_OP_MODE_12  # drive follows the command value
                if mode == 8 and self._following_error_flag:
                    extra |= SW_OP_MODE_13
            elif mode == 1:
                if self._ppm_ack:
                    extra |= SW_OP_MODE_12
                if not self._profile.active:
                    extra |= SW_TARGET_REACHED
                if self._following_error_flag:
                    extra |= SW_OP_MODE_13
            elif mode == 3:
                if self._profile.velocity_inc_s == self._profile.target_velocity_inc_s:
                    extra |= SW_TARGET_REACHED
            elif mode == 6:
                if self._homing_attained:
                    extra |= SW_OP_MODE_12 | SW_TARGET_REACHED
                if self._homing_error:
                    extra |= SW_OP_MODE_13
        elif state is DriveState.QUICK_STOP_ACTIVE and self._ramp_rpm == 0.0:
            extra |= SW_TARGET_REACHED
        sw = self.sm.statusword(extra)
        if self._statusword_plain and 0 <= sw <= 0xFFFF:  # `_set` without its checks (see `_plain`)
            self._vals[0x6041, 0] = sw
            self._dirty.add((0x6041, 0))
        else:
            self._set(0x6041, 0, sw)

    def _tpdo_codec(self, cfg: PdoConfig) -> tuple[struct.Struct, tuple[tuple[int, int], ...]] | None:
        """A struct packing the TPDO's entries from their values, if all are whole integers (else None)."""
        if cfg.number not in self._tpdo_codecs:
            codec = self._pdo_struct(cfg)
            self._tpdo_codecs[cfg.number] = None if codec is None else (codec[0], tuple(f[:2] for f in codec[1]))
        return self._tpdo_codecs[cfg.number]

    def _tpdo_bytes(self, cfg: PdoConfig) -> bytes:
        codec = self._tpdo_codec(cfg)
        if codec is not None:  # the bytes the data store holds (or will hold) for these values
            st, keys = codec
            vals = self._vals
            try:  # the cached values (what `value` returns), without a call per object
                return st.pack(*[vals[k] for k in keys])
            except KeyError:
                value = self.value
                return st.pack(*[value(i, s) for i, s in keys])
        self._flush_store()
        store = self.node.data_store
        return b"".join(bytes(store.get(index, {}).get(sub) or self.node.get_data(index, sub))
                        for index, sub, _ in cfg.entries)

    def _send_tpdo(self, cfg: PdoConfig, only_if_changed: bool = False) -> None:
        data = self._tpdo_bytes(cfg)
        if only_if_changed and self._last_tpdo_data.get(cfg.number) == data:
            return
        self._last_tpdo_data[cfg.number] = data
        self.rig.network.send_message(cfg.cob_id, data)

    def _send_event_tpdos(self, operational: bool = False) -> None:
        """Event TPDOs (254/255): sent when their data changed, at most once per inhibit time
        (0x1800:03, 100 us units, counted in SYNC time); a change held back is sent at the first SYNC
        after the inhibit time. operational: the caller has just checked the NMT state."""
        if not operational and self.nmt_state != OPERATIONAL:
            return
        now = self.rig.sim_time_s
        for cfg in self._event_tpdos:
            if self._last_tpdo_data.get(cfg.number) == self._tpdo_bytes(cfg):
                continue
            inhibit_s = int(self.value(0x1800 + cfg.number - 1, 3)) * 1e-4
            last = self._event_last_sent.get(cfg.number)
            if last is not None and now - last < inhibit_s - 1e-12:
                continue  # held back: sent by the first call after the inhibit time
            self._send_tpdo(cfg)
            self._event_last_sent[cfg.number] = now

    def _supervise(self, now: float) -> None:
        """Wall-clock monitors, run by the rig's supervisor thread under the lock."""
        if not self._booted:
            return
        for c in self._consumers:
            if self.rig.heartbeat_clock == "wall" and c.last_seen is not None and \
                    now - c.last_seen > c.time_ms / 1000.0:
                c.last_seen = None
                self._raise_fault(FAULT_HEARTBEAT)
        if self.rig.rpdo_timeout_clock == "wall" and self.nmt_state == OPERATIONAL:
            for number, w in self._rpdo_watch.items():
                if w.armed and now - w.last_wall > self._rpdos[number - 1].event_timer_ms / 1000.0:
                    w.armed = False
                    self._raise_fault(FAULT_RPDO_TIMEOUT)
        # Without SYNC the drive still finishes its reaction in real time.
        if now - self.rig.last_sync_wall > self.rig.stalled_sync_s:
            if self.sm.state is DriveState.FAULT_REACTION_ACTIVE:
                self.sm.fault_reaction_done()
            elif self.sm.state is DriveState.QUICK_STOP_ACTIVE:
                self._ramp_rpm = 0.0
                self.sm.quick_stop_done()
        self._update_statusword()
        self._send_event_tpdos()


class Epos4RigEmulator:
    """Emulated EPOS4 drives on one CAN bus, advancing a shared `RigPlant` in lock-step with SYNC.

    channel/interface: python-can bus to open (default `interface="virtual"`), or pass `bus`.
    node_ids: one drive per id; drive k drives axis k of `plant` (default `IdealServoPlant`).
    rpdo_timeout_clock, heartbeat_clock: "wall" or "sync" (see module docstring).
    od_kwargs: passed to `build_epos4_od` (motor data).
    delivery: "direct" (default for a virtual bus the emulator opens): a `canbus.DirectVirtualBus`
        hands every frame to the drives inside the sender's `send()`, so a SYNC is answered (plant
        advanced, TPDOs queued) before the master's send returns, with no receive thread; "thread" (the
        only choice for another interface or a given `bus`): canopen's notifier thread receives.

    Use as a context manager or call `start()` / `close()`; `start()` boots every drive (boot-up
    message, PRE-OPERATIONAL).
    """

    def __init__(
        self,
        channel: str | None = None,
        node_ids: Sequence[int] = (1, 2),
        plant: RigPlant | None = None,
        *,
        interface: str = "virtual",
        bus: can.BusABC | None = None,
        rpdo_timeout_clock: RpdoClock = "wall",
        heartbeat_clock: RpdoClock = "wall",
        supervisor_period_s: float = 0.002,
        stalled_sync_s: float = 0.1,
        od_kwargs: dict[str, int] | None = None,
        delivery: Literal["direct", "thread"] | None = None,
    ) -> None:
        if bus is None and channel is None:
            raise ValueError("give a python-can `bus` or a `channel` to open")
        if delivery is None:
            delivery = "direct" if bus is None and interface == "virtual" else "thread"
        if delivery not in ("direct", "thread"):
            raise ValueError(f"delivery must be 'direct' or 'thread', got {delivery!r}")
        if delivery == "direct" and (bus is not None or interface != "virtual"):
            raise ValueError("delivery='direct' needs the emulator's own virtual bus (no `bus`, interface 'virtual')")
        self.delivery = delivery
        ids = list(node_ids)
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"node_ids must be distinct and non-empty, got {node_ids!r}")
        if rpdo_timeout_clock not in ("wall", "sync"):
            raise ValueError(f"rpdo_timeout_clock must be 'wall' or 'sync', got {rpdo_timeout_clock!r}")
        if plant is None:
            plant = IdealServoPlant(len(ids))
        if not isinstance(plant, RigPlant):
            raise TypeError(f"plant must implement RigPlant, got {type(plant).__name__}")
        if plant.n_axes != len(ids):
            raise ValueError(f"plant has {plant.n_axes} axes but {len(ids)} node ids were given")
        if supervisor_period_s <= 0 or stalled_sync_s <= 0:
            raise ValueError("supervisor_period_s and stalled_sync_s must be > 0")
        self.channel = channel
        self.interface = interface
        self._bus = bus
        self._own_bus = bus is None
        self.plant = plant
        self.rpdo_timeout_clock: RpdoClock = rpdo_timeout_clock
        if heartbeat_clock not in ("wall", "sync"):
            raise ValueError(f"heartbeat_clock must be 'wall' or 'sync', got {heartbeat_clock!r}")
        self.heartbeat_clock: RpdoClock = heartbeat_clock
        self.supervisor_period_s = supervisor_period_s
        self.stalled_sync_s = stalled_sync_s
        self._lock = threading.RLock()
        self.network = _EmulatorNetwork()
        self.network.NOTIFIER_CYCLE = 0.02  # fast shutdown
        self.drives = [Epos4DriveEmulator(self, nid, k, **(od_kwargs or {})) for k, nid in enumerate(ids)]
        self.sync_count = 0
        self.sim_time_s = 0.0
        self.sync_period_now_s = 0.001  # the period the current SYNC advances (0x60C2, read once per SYNC)
        self.last_sync_wall = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._period_warned = False
        self._started = False

    def drive(self, node_id: int) -> Epos4DriveEmulator:
        for d in self.drives:
            if d.node_id == node_id:
                return d
        raise KeyError(f"no emulated drive with node id {node_id}")

    def start(self) -> Epos4RigEmulator:
        if self._started:
            return self
        if self._bus is None:
            if self.delivery == "direct":
                self._bus = DirectVirtualBus(str(self.channel), self.network.listeners, self._lock)
            else:
                self._bus = can.Bus(interface=self.interface, channel=self.channel)
        self.network.bus = self._bus
        if self.delivery == "thread":
            self.network.connect()
        with self._lock:
            for d in self.drives:
                d._attach(self.network)
            self.network.subscribe(0x80, self._on_sync)
            for d in self.drives:
                d._reset(application=True)
        self._stop.clear()
        self._thread = threading.Thread(target=self._supervisor, name="epos4-emulator-supervisor", daemon=True)
        self._thread.start()
        self._started = True
        return self

    def close(self) -> None:
        if not self._started:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            for d in self.drives:
                d._detach(self.network)
            self.network.unsubscribe(0x80, self._on_sync)
        if self._own_bus:
            self.network.disconnect()
            self._bus = None
        else:
            if self.network.notifier is not None:
                self.network.notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
            self.network.bus = None
        self._started = False

    def __enter__(self) -> Epos4RigEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def refresh_feedback(self) -> None:
        """Re-read the plant's feedback into every drive (after the plant was reset or moved from outside)."""
        with self._lock:
            for d, fb in zip(self.drives, self.plant.feedback(), strict=True):
                d._last_feedback = fb
                d._hold_inc = fb.position_inc

    def sync_period_s(self) -> float:
        """0x60C2 of the first drive (s); a warning (once) when the drives disagree."""
        periods = [d.sync_period_s() for d in self.drives]
        if not self._period_warned and any(abs(p - periods[0]) > 1e-12 for p in periods):
            self._period_warned = True
            logger.warning("drives disagree on 0x60C2 (%s); advancing the plant by %g s", periods, periods[0])
        return periods[0]

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.sync_count += 1
            self.last_sync_wall = time.monotonic()
            period = self.sync_period_now_s = self.sync_period_s()
            commands = [d._sync_latch(period) for d in self.drives]
            self.plant.apply(commands)
            self.plant.advance(period)
            self.sim_time_s += period
            feedback = list(self.plant.feedback())
            for d, fb in zip(self.drives, feedback, strict=True):
                d._sync_publish(fb)

    def _supervisor(self) -> None:
        # With both clocks on SYNC time the only wall-clock duty left is finishing reactions when SYNC
        # stalls: then the thread wakes a few times per `stalled_sync_s` and leaves the lock (and the
        # GIL) to the lock-step loop while SYNCs arrive. A wake-up every 2 ms costed the loop far more
        # than its work on a loaded host (a thread holding the GIL can be descheduled).
        sync_clocks = self.rpdo_timeout_clock == "sync" and self.heartbeat_clock == "sync"
        period = max(self.supervisor_period_s, self.stalled_sync_s / 4) if sync_clocks else self.supervisor_period_s
        while not self._stop.wait(period):
            if sync_clocks and time.monotonic() - self.last_sync_wall <= self.stalled_sync_s:
                continue
            try:
                with self._lock:
                    now = time.monotonic()
                    for d in self.drives:
                        d._supervise(now)
            except Exception:  # keep supervising; the error is visible in the log
                logger.exception("EPOS4 emulator supervisor failed")


__all__ = [
    "Epos4DriveEmulator",
    "Epos4RigEmulator",
    "PdoConfig",
    "FAULT_FOLLOWING_ERROR",
    "FAULT_HEARTBEAT",
    "FAULT_RPDO_TIMEOUT",
    "FAULT_SOFTWARE_LIMIT",
]
