"""Recording of hardware runs, and decoding of the CAN traffic into control cycles (live and on replay).

What a run leaves in its `record_dir` (all written as the run goes, flushed at least every second, so a
killed run leaves everything up to the kill readable):

* `can.asc` (or `.blf`): every CAN frame the master sent and received, through `can.Logger`.
* `ft_frames.csv`: every valid F/T frame with the control cycle that consumed it (`FT_COLUMNS`).
* `samples.csv`: the backend's samples, one row per control cycle (`SAMPLE_COLUMNS`), SI units.
* `run.json`: what the replay needs to decode the log (node ids, PDO maps, SYNC period, home offsets)
  and, per `reset()`, the cycle at t = 0 and the seed.

`BusDecoder` turns the frame sequence into `CycleData`: cycle k starts with the k-th SYNC; the RPDOs sent
before it are its set-points; it is complete when every drive's cyclic TPDOs after that SYNC arrived; the
statusword is the newest event TPDO seen up to then. Live, the decoder is the first listener on the bus
and is fed every sent frame before it goes out, so it sees exactly the order the log holds, and the replay
of the log yields the same cycles.
"""

from __future__ import annotations

import csv
import json
import os
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can

from .canbus import LockStepNetwork
from .epos4_master import DriveFault, PdoLayout, decode_emcy

FT_COLUMNS = ("cycle", "timestamp_us", "status", "fx_N", "fy_N", "fz_N", "mx_Nm", "my_Nm", "mz_Nm", "temperature_C")
SAMPLE_COLUMNS = (
    "cycle", "t_s", "tool_counts", "tissue_counts", "tool_current_mA", "tissue_current_mA",
    "fx_N", "fy_N", "fz_N", "mx_Nm", "my_Nm", "mz_Nm", "wrench_t_s", "wrench_fresh",
    "tool_position_ref_m", "tissue_position_ref_m", "tool_following_error_m", "tissue_following_error_m",
    "tool_target_reached", "tissue_target_reached", "tool_statusword", "tissue_statusword", "force_N",
)
_UNSIGNED = {0x6040, 0x6041, 0x1001}


class CsvRecorder:
    """A CSV time series written as the run goes: rows are kept in order and written (then flushed and
    fsynced) at least every `flush_s` seconds of wall time, or when `batch` rows are waiting. Values are
    written with `repr` (exact round trip of every float)."""

    def __init__(self, path: Path, columns: Sequence[str], flush_s: float = 1.0, batch: int = 2000) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self._file: IO[str] = open(self.path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.columns)
        self.flush_s = flush_s
        self.batch = batch
        self._rows: list[list[Any]] = []
        self._last_flush = time.monotonic()
        self.flush()

    def write(self, values: Sequence[Any]) -> None:
        if len(values) != len(self.columns):
            raise ValueError(f"row has {len(values)} values for {len(self.columns)} columns in {self.path}")
        # float(v): numpy floats print as np.float64(...); csv writes a float with repr (the exact round trip)
        self._rows.append([float(v) if isinstance(v, float) else v for v in values])
        if len(self._rows) >= self.batch or time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        if not self._file.closed:
            if self._rows:
                self._writer.writerows(self._rows)
                self._rows.clear()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()


def read_csv(path: Path) -> dict[str, list[float]]:
    """Read a `CsvRecorder` file into columns of floats; an incomplete last row (a killed run) is dropped."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty file (no header)")
    header, body = rows[0], rows[1:]
    complete = []
    for k, row in enumerate(body):
        try:
            values = [float(v) for v in row]
        except ValueError:
            values = []
        if len(values) != len(header):
            if k == len(body) - 1:
                break  # the row being written when the run was killed
            raise ValueError(f"{path}: row {k + 2} has {len(row)} fields for {len(header)} columns")
        complete.append(values)
    return {name: [r[i] for r in complete] for i, name in enumerate(header)}


class CanRecorder(can.Listener):
    """`can.Logger` (.asc or .blf) fed by the receive path (received frames) and the control loop (sent
    frames). Frames are kept in order in a list and written in one batch at least every `flush_s` seconds
    of wall time (then flushed and fsynced), or when `batch` frames are waiting: one lock and one clock
    read per frame instead of a formatted write, and a killed run loses at most the last `flush_s`."""

    def __init__(self, path: Path, flush_s: float = 1.0, batch: int = 4096) -> None:
        self.path = Path(path)
        self._logger = can.Logger(str(self.path))
        self._lock = threading.Lock()
        self.flush_s = flush_s
        self.batch = batch
        self._pending: list[can.Message] = []
        self._last_flush = time.monotonic()
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if self._logger is None:
                return
            pending = self._pending
            pending.append(msg)
            self.frames += 1
            if len(pending) >= self.batch or time.monotonic() - self._last_flush >= self.flush_s:
                self._flush()

    def _flush(self) -> None:
        log = self._logger
        if log is None:
            return
        write = log.on_message_received
        for msg in self._pending:
            write(msg)
        self._pending.clear()
        f = getattr(log, "file", None)
        if f is not None and not f.closed:
            f.flush()
            os.fsync(f.fileno())
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        """Write, flush and fsync every frame so far."""
        with self._lock:
            self._flush()

    def stop(self) -> None:
        with self._lock:
            if self._logger is not None:
                self._flush()
                self._logger.stop()
                self._logger = None


class TappedNetwork(LockStepNetwork):
    """A canopen `Network` whose sent frames also go to `taps` (before they are sent), and whose received
    frames reach `taps` before canopen's own listener; read by a `canbus.BusReceiver` (lock-step cycles
    receive in the control loop's thread)."""

    def __init__(self, taps: Sequence[can.Listener] = ()) -> None:
        super().__init__(taps=taps)

    def install_rx_taps(self) -> None:
        """Kept for callers of the notifier-based version: the taps are the receiver's first listeners."""
        if self.receiver is None:
            raise RuntimeError("connect() the network first")


# ------------------------------------------------------------------------------------------ decoding
@dataclass
class CycleData:
    """One lock-step cycle as the bus carried it (drive units, lists in drive order).

    targets / controlwords: the RPDO sent before this cycle's SYNC (None if none was sent);
    values: per drive, every cyclic TPDO object (index, subindex) -> raw value; statuswords: newest;
    emcy: EMCY frames received since the previous cycle completed; heartbeats: node ids heard.
    """

    cycle: int
    targets: list[int | None]
    controlwords: list[int | None]
    values: list[dict[tuple[int, int], int]]
    statuswords: list[int]
    emcy: list[DriveFault] = field(default_factory=list)
    heartbeats: set[int] = field(default_factory=set)

    def position_inc(self, k: int) -> int:
        return self.values[k][(0x6064, 0)]

    def current_mA(self, k: int, nominal_current_mA: float = 0.0) -> float:
        v = self.values[k]
        if (0x30D1, 1) in v:
            return float(v[(0x30D1, 1)])
        return v[(0x30D2, 1)] * nominal_current_mA / 1000.0


def _decode(layout: PdoLayout, data: bytes) -> dict[tuple[int, int], int]:
    codec = _CODECS.get(layout)
    if codec is None:
        fmt = "<" + "".join({8: "B", 16: "H", 32: "I"}[e.bits] if e.index in _UNSIGNED else
                            {8: "b", 16: "h", 32: "i"}[e.bits] for e in layout.entries)
        codec = _CODECS[layout] = (struct.Struct(fmt), layout.keys())
    unpack, keys = codec
    if len(data) >= unpack.size:  # precompiled: int.from_bytes per entry was a visible share of a cycle
        return dict(zip(keys, unpack.unpack_from(data), strict=True))
    out, offset = {}, 0  # a short frame: what it holds, as before
    for e in layout.entries:
        n = e.bits // 8
        out[(e.index, e.subindex)] = int.from_bytes(data[offset:offset + n], "little",
                                                    signed=e.index not in _UNSIGNED)
        offset += n
    return out


_CODECS: dict[PdoLayout, tuple[struct.Struct, tuple[tuple[int, int], ...]]] = {}


class BusDecoder(can.Listener):
    """Decode lock-step cycles from the frame stream (see the module docstring).

    node_ids: drives in axis order; rpdo: each drive's RPDO1 layout (COB-ID 0x200 + id); tpdos: the TPDO
    layouts (TPDOn on COB-ID 0x80 + 0x100 n + id). Completed cycles are kept in `cycles` (a dict by cycle
    number, all of them unless `keep` limits it); `wait(cycle)` blocks until one is complete.
    """

    def __init__(self, node_ids: Sequence[int], rpdo: PdoLayout, tpdos: Sequence[PdoLayout],
                 keep: int | None = None) -> None:
        self.node_ids = list(node_ids)
        self.rpdo = rpdo
        self.tpdos = list(tpdos)
        self._index = {nid: k for k, nid in enumerate(self.node_ids)}
        self._tpdo_cob: dict[int, tuple[int, PdoLayout]] = {}
        for k, nid in enumerate(self.node_ids):
            for n, layout in enumerate(self.tpdos, start=1):
                self._tpdo_cob[0x80 + 0x100 * n + nid] = (k, layout)
        self._rpdo_cob = {0x200 + nid: k for k, nid in enumerate(self.node_ids)}
        self._n_cyclic = sum(1 for t in self.tpdos if t.cyclic)
        self.keep = keep
        self._cond = threading.Condition()
        self.cycle = 0  # SYNCs seen
        self.cycles: dict[int, CycleData] = {}
        self._oldest = 0  # no cycle below this number is kept
        self.last_complete = 0
        n = len(self.node_ids)
        self._statuswords = [0] * n
        self._next_targets: list[int | None] = [None] * n
        self._next_cws: list[int | None] = [None] * n
        self._open: CycleData | None = None
        self._got: list[int] = [0] * n
        self._emcy: list[DriveFault] = []
        self._heard: set[int] = set()
        self.heartbeat_cycle: dict[int, int] = {}
        self.heartbeat_wall: dict[int, float] = {}
        self.emcy_log: list[tuple[int, DriveFault]] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        cob, data = msg.arbitration_id, msg.data
        with self._cond:
            if cob == 0x80 and not data:
                self._start_cycle()
            elif cob in self._rpdo_cob:
                k = self._rpdo_cob[cob]
                v = _decode(self.rpdo, data)
                self._next_cws[k] = v.get((0x6040, 0))
                target = [val for key, val in v.items() if key != (0x6040, 0)]
                self._next_targets[k] = target[0] if target else None
            elif cob in self._tpdo_cob:
                k, layout = self._tpdo_cob[cob]
                v = _decode(layout, data)
                if (0x6041, 0) in v:
                    self._statuswords[k] = v[(0x6041, 0)]
                if layout.cyclic and self._open is not None:
                    self._open.values[k].update(v)
                    self._got[k] += 1
                    if all(g >= self._n_cyclic for g in self._got):
                        self._complete()
            elif 0x81 <= cob <= 0xFF and (cob - 0x80) in self._index and len(data) == 8:
                fault = decode_emcy(cob - 0x80, data, msg.timestamp)
                self._emcy.append(fault)
                self.emcy_log.append((self.cycle, fault))
            elif 0x701 <= cob <= 0x77F and (cob - 0x700) in self._index and data:
                nid = cob - 0x700
                self._heard.add(nid)
                self.heartbeat_cycle[nid] = self.cycle
                self.heartbeat_wall[nid] = time.monotonic()

    def _start_cycle(self) -> None:
        self.cycle += 1
        n = len(self.node_ids)
        self._open = CycleData(self.cycle, list(self._next_targets), list(self._next_cws),
                               [{} for _ in range(n)], list(self._statuswords))
        self._next_targets, self._next_cws = [None] * n, [None] * n
        self._got = [0] * n

    def _complete(self) -> None:
        c = self._open
        assert c is not None
        c.statuswords = list(self._statuswords)
        c.emcy, self._emcy = self._emcy, []
        c.heartbeats, self._heard = self._heard, set()
        self.cycles[c.cycle] = c
        self.last_complete = c.cycle
        if self.keep is not None:  # drop what fell out of `keep` (cycle numbers only grow: amortised O(1))
            while self._oldest <= c.cycle - self.keep:
                self.cycles.pop(self._oldest, None)
                self._oldest += 1
        self._open = None
        self._cond.notify_all()

    def get(self, cycle: int) -> CycleData | None:
        with self._cond:
            return self.cycles.get(cycle)

    def latest_statuswords(self) -> list[int]:
        with self._cond:
            return list(self._statuswords)


def decode_log(path: Path, decoder: BusDecoder) -> BusDecoder:
    """Feed every frame of a CAN log (`can.LogReader`: .asc, .blf, .log) to `decoder`."""
    for msg in can.LogReader(str(path)):
        decoder.on_message_received(msg)
    return decoder


def layout_to_json(layout: PdoLayout) -> dict[str, Any]:
    return {"name": layout.name, "entries": [[e.index, e.subindex, e.bits] for e in layout.entries],
            "transmission_type": layout.transmission_type, "inhibit_time_100us": layout.inhibit_time_100us}


def layout_from_json(d: dict[str, Any]) -> PdoLayout:
    return PdoLayout.of(d["name"], *[tuple(e) for e in d["entries"]], transmission_type=d["transmission_type"],
                        inhibit_time_100us=d["inhibit_time_100us"])


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def frames_by_cycle(rows: dict[str, list[float]]) -> dict[int, list[tuple[int, int, tuple[float, ...]]]]:
    """ft_frames.csv columns -> {cycle: [(timestamp_us, status, wrench6), ...]} in file order."""
    out: dict[int, list[tuple[int, int, tuple[float, ...]]]] = {}
    names = ("fx_N", "fy_N", "fz_N", "mx_Nm", "my_Nm", "mz_Nm")
    for i, c in enumerate(rows.get("cycle", [])):
        w = tuple(rows[n][i] for n in names)
        out.setdefault(int(c), []).append((int(rows["timestamp_us"][i]), int(rows["status"][i]), w))
    return out

