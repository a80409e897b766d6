"""The four per-step messages (signals, servos, EMG block, control) of many steps, encoded
at once as the MCAP message records of a chunk.

Encoding each message as it is written costs about 30 us a step in Python (four encoders, four
record headers, four index entries), a third of a simulated step. Every field of these
messages has a fixed width except a few varints (step numbers, sample index, timing), so the
records of consecutive steps whose varints have the same widths share one byte layout: a row
of constants (keys, lengths, record headers) with holes for values. :class:`StepRecords`
keeps each step's values and, when asked (at the close of a chunk, or before any other
message), lays them out as one byte matrix (a row of each source's values a step) and fills
the holes of all its rows with one compiled kernel, straight into the chunk's bytes in step
order (rows of other widths, as a paced loop's timing makes them, are filled layout by
layout, each at its own place). The bytes are those of the per-message encoders in
``schemas/wire.py`` and ``capture/mcap_writer.py``, record for record
(``tests/test_step_records.py`` checks both against each other and against the protobuf
runtime).
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..schemas import common_pb2, control_pb2, emg_pb2, servos_pb2, signals_pb2
from ..schemas.wire import key as _key
from ..schemas.wire import varint as _varint
from . import ax12
from .devices import ServoReading
from .messages import JOINT_ENUM, MODES

_OP_MESSAGE = 0x05
_RECORD_FIXED = 2 + 4 + 8 + 8  # channel, sequence, log time, publish time
_HEADER = struct.Struct("<BQH")  # opcode, record length, channel

# integer values of a row, as columns of one uint64 matrix
(
    _STEP, _STATUS, _VALID, _FIRST, _SPC, _GAP, _SELECTED, _PRESSES, _SWITCHED, _MODE,
    _PERIOD, _LATENESS, _COMPUTE, _OVERRUNS, _N_INTS,
) = range(15)  # fmt: skip
_VARINTS = (_STEP, _STATUS, _FIRST, _SPC, _GAP, _PRESSES, _PERIOD, _LATENESS, _COMPUTE, _OVERRUNS)
_LIMITS = np.array([1 << (7 * k) for k in range(1, 10)], dtype=np.uint64)
_ORDER_ENUMS: dict[tuple[int, ...], tuple[int, ...]] = {}

# the 12 values of a ServoReading, reordered to ServoState's fixed32 and bool fields
_READING_ORDER = [0, 7, 8, 1, 2, 3, 4, 5, 6, 9, 10, 11]  # id, goal, speed, pos .. ok


def _fields(descriptor) -> dict[str, int]:  # noqa: ANN001
    return {f.name: f.number for f in descriptor.fields}


class _Row:
    """The bytes of one row with holes: constants, and slots each filled from one column of
    a named per-row source (``dtype`` a numpy type, or ``None`` for a varint whose width is
    fixed by the layout)."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.slots: list[tuple[str, int, int, str | None, int]] = []  # src, col, at, dtype, width

    def const(self, b: bytes) -> None:
        self.data += b

    def fixed(self, source: str, column: int, dtype: str) -> None:
        size = np.dtype(dtype).itemsize
        self.slots.append((source, column, len(self.data), dtype, size))
        self.data += bytes(size)

    def varint(self, column: int, width: int) -> None:
        """A varint of integer column ``column`` (one of ``_VARINTS``), ``width`` bytes."""
        self.slots.append(("var", _VARINTS.index(column), len(self.data), None, width))
        self.data += bytes(width)

    def embed(self, other: _Row) -> None:
        shift = len(self.data)
        self.data += other.data
        self.slots += [(s, c, at + shift, d, w) for s, c, at, d, w in other.slots]


# the per-row sources of the slots, in this order in a row's bytes, each as the numpy type
# its values are kept in; a slot takes the first (little-endian, low) bytes of its source's
# element, which for every slot is the value the slot's own type holds
_SOURCES = (
    ("ints", "<u8"), ("raw", "<f8"), ("norm", "<f8"), ("act", "<f8"), ("servo_i", "<u4"),
    ("servo_f", "<f8"), ("bus", "<u4"), ("emg", "<f4"), ("rate", "<f8"), ("vel", "<f8"),
    ("order", "<u8"), ("seq", "<u4"), ("times", "<u8"),
)  # fmt: skip
_SOURCE_INDEX = {name: k for k, (name, _) in enumerate(_SOURCES)}
_SOURCE_SIZE = [np.dtype(d).itemsize for _, d in _SOURCES]


_FILL_SIGNATURE = (
    "void(uint8[::1], int64[::1], int64[::1], uint8[::1], uint8[:, ::1], int64[:, ::1],"
    " int64[:, ::1], int64[:, ::1])"
)


def _fill_rows(out, starts, rows, template, src, fixed, var, var_slots):  # noqa: ANN001, ANN202
    """Rows ``rows`` of one layout into ``out`` at ``starts[row]``: the template, then each
    fixed slot (at, offset in the row's source bytes, bytes) and each varint slot (at,
    column of ``var``, width in bytes: 7 bits a byte, the high bit on all but the last).

    ``var`` holds the uint64 varint values as int64 (the same bits): a shift by 7 is made
    logical by clearing the 7 bits an arithmetic shift copies in. (Loops, not slices and
    unsigned scalars: they take several times as long to compile.)"""
    size = template.shape[0]
    for i in range(rows.shape[0]):
        r = rows[i]
        o = starts[r]
        for b in range(size):
            out[o + b] = template[b]
        for s in range(fixed.shape[0]):
            at = o + fixed[s, 0]
            off = fixed[s, 1]
            for b in range(fixed[s, 2]):
                out[at + b] = src[r, off + b]
        for s in range(var_slots.shape[0]):
            at = o + var_slots[s, 0]
            v = var[r, var_slots[s, 1]]
            w = var_slots[s, 2]
            for b in range(w - 1):
                out[at + b] = (v & 0x7F) | 0x80
                v = (v >> 7) & 0x01FFFFFFFFFFFFFF
            out[at + w - 1] = v & 0x7F


@functools.cache
def _fill_kernel() -> Callable[..., None]:
    """:func:`_fill_rows` compiled (or loaded from numba's cache) at its first use."""
    return njit(_FILL_SIGNATURE, cache=True)(_fill_rows)


class _Layout:
    """The byte layout of one row (four message records) and its slots; ``message_spans``
    are (start, end) of each message's data in the row."""

    def __init__(self, row: _Row, message_spans: list[tuple[int, int]], record_starts: list[int]):
        self.template = np.frombuffer(bytes(row.data), dtype=np.uint8).copy()
        self.size = len(row.data)
        self.slots = row.slots
        self.message_spans = message_spans
        self.record_starts = record_starts
        self.var_slots = np.array(
            [(at, col, w) for src, col, at, _, w in row.slots if src == "var"], dtype=np.int64
        ).reshape(-1, 3)
        self._fixed: dict[tuple[int, ...], np.ndarray] = {}

    def fixed(self, bases: tuple[int, ...]) -> np.ndarray:
        """(at, offset in the row's source bytes, bytes) of each fixed slot, sources starting
        at ``bases`` in a row's bytes."""
        f = self._fixed.get(bases)
        if f is None:
            rows: list[list[int]] = []
            for src, col, at, _, w in sorted(self.slots, key=lambda slot: slot[2]):
                if src != "var":
                    k = _SOURCE_INDEX[src]
                    off = bases[k] + col * _SOURCE_SIZE[k]
                    if (
                        rows
                        and rows[-1][0] + rows[-1][2] == at
                        and rows[-1][1] + rows[-1][2] == off
                    ):
                        rows[-1][2] += w  # adjacent in the row and in the source: one copy
                    else:
                        rows.append([at, off, w])
            f = self._fixed[bases] = np.array(rows, dtype=np.int64).reshape(-1, 3)
        return f


def _embed(r: _Row, number: int, body: _Row) -> None:
    """``body`` as the embedded message of field ``number`` of ``r``."""
    r.const(_key(number, 2) + _varint(len(body.data)))
    r.embed(body)


def _doubles(numbers: list[int], source: str) -> _Row:
    """A message of double fields ``numbers``, the values from ``source``'s columns."""
    body = _Row()
    for col, number in enumerate(numbers):
        body.const(_key(number, 1))
        body.fixed(source, col, "<f8")
    return body


def _signals_row(widths: dict[int, int]) -> _Row:
    fs = _fields(signals_pb2.Signals.DESCRIPTOR)
    ss = sorted(f.number for f in signals_pb2.SignalSet.DESCRIPTOR.fields)
    jv = sorted(f.number for f in common_pb2.JointValues.DESCRIPTOR.fields)
    r = _Row()
    r.const(_key(fs["step"], 0))
    r.varint(_STEP, widths[_STEP])
    for name, source in (("raw", "raw"), ("normalised", "norm")):
        _embed(r, fs[name], _doubles(ss, source))
    _embed(r, fs["activity"], _doubles(jv, "act"))
    r.const(_key(fs["valid"], 0))
    r.fixed("ints", _VALID, "u1")
    r.const(_key(fs["status"], 0))
    r.varint(_STATUS, widths[_STATUS])
    return r


def _servos_row(widths: dict[int, int], n_servos: int) -> _Row:
    fs = _fields(servos_pb2.Servos.DESCRIPTOR)
    st = servos_pb2.ServoState.DESCRIPTOR
    bus = servos_pb2.BusStatus.DESCRIPTOR
    r = _Row()
    r.const(_key(fs["step"], 0))
    r.varint(_STEP, widths[_STEP])
    ints = ("id", "goal_position", "moving_speed", "present_position", "present_speed",
            "present_load", "present_voltage", "present_temperature", "moving", "error_bits",
            "retries", "ok")  # fmt: skip
    doubles = ("position_rad", "velocity_rad_s", "load_fraction", "voltage_v", "temperature_c")
    for j in range(n_servos):
        body = _Row()
        for f in sorted(st.fields, key=lambda f: f.number):
            if f.name == "joint":
                body.const(_key(f.number, 0) + bytes((JOINT_ENUM[j],)))
            elif f.name in doubles:
                body.const(_key(f.number, 1))
                body.fixed("servo_f", j * len(doubles) + doubles.index(f.name), "<f8")
            elif f.type == f.TYPE_BOOL:
                body.const(_key(f.number, 0))
                body.fixed("servo_i", j * len(ints) + ints.index(f.name), "u1")
            else:  # fixed32
                body.const(_key(f.number, 5))
                body.fixed("servo_i", j * len(ints) + ints.index(f.name), "<u4")
        _embed(r, fs["servos"], body)
    body = _Row()
    for col, f in enumerate(sorted(bus.fields, key=lambda f: f.number)):
        if f.type == f.TYPE_BOOL:
            body.const(_key(f.number, 0))
            body.fixed("bus", col, "u1")
        else:
            body.const(_key(f.number, 5))
            body.fixed("bus", col, "<u4")
    _embed(r, fs["bus"], body)
    return r


def _emg_row(widths: dict[int, int], names: tuple[str, ...], n_values: int) -> _Row:
    fs = _fields(emg_pb2.EmgBlock.DESCRIPTOR)
    r = _Row()
    r.const(_key(fs["step"], 0))
    r.varint(_STEP, widths[_STEP])
    r.const(_key(fs["first_sample_index"], 0))
    r.varint(_FIRST, widths[_FIRST])
    r.const(_key(fs["sample_rate_hz"], 1))
    r.fixed("rate", 0, "<f8")
    for name in names:
        b = name.encode()
        r.const(_key(fs["channel_names"], 2) + _varint(len(b)) + b)
    r.const(_key(fs["samples_per_channel"], 0))
    r.varint(_SPC, widths[_SPC])
    r.const(_key(fs["samples"], 2) + _varint(4 * n_values))
    for col in range(n_values):
        r.fixed("emg", col, "<f4")
    r.const(_key(fs["gap_samples"], 0))
    r.varint(_GAP, widths[_GAP])
    return r


def _control_row(widths: dict[int, int], n_order: int) -> _Row:
    fs = _fields(control_pb2.Control.DESCRIPTOR)
    ts = _fields(control_pb2.LoopTiming.DESCRIPTOR)
    jv = sorted(f.number for f in common_pb2.JointValues.DESCRIPTOR.fields)
    r = _Row()
    r.const(_key(fs["step"], 0))
    r.varint(_STEP, widths[_STEP])
    r.const(_key(fs["selected_joint"], 0))
    r.fixed("ints", _SELECTED, "u1")
    r.const(_key(fs["switching_order"], 2) + _varint(n_order))
    for col in range(n_order):
        r.fixed("order", col, "u1")
    r.const(_key(fs["switch_presses"], 0))
    r.varint(_PRESSES, widths[_PRESSES])
    r.const(_key(fs["switched"], 0))
    r.fixed("ints", _SWITCHED, "u1")
    _embed(r, fs["commanded_velocity_rad_s"], _doubles(jv, "vel"))
    r.const(_key(fs["mode"], 0))
    r.fixed("ints", _MODE, "u1")
    body = _Row()
    for name, col in (
        ("period_ns", _PERIOD), ("lateness_ns", _LATENESS), ("compute_ns", _COMPUTE),
        ("overruns", _OVERRUNS),
    ):  # fmt: skip
        body.const(_key(ts[name], 0))
        body.varint(col, widths[col])
    _embed(r, fs["timing"], body)
    return r


def _layout(
    widths: dict[int, int],
    channels: tuple[int, int, int, int],
    n_servos: int,
    names: tuple[str, ...],
    n_emg: int,
    n_order: int,
) -> _Layout:
    bodies = (
        _signals_row(widths),
        _servos_row(widths, n_servos),
        _emg_row(widths, names, n_emg),
        _control_row(widths, n_order),
    )
    row = _Row()
    spans, starts = [], []
    for k, (cid, body) in enumerate(zip(channels, bodies, strict=True)):
        starts.append(len(row.data))
        row.const(_HEADER.pack(_OP_MESSAGE, _RECORD_FIXED + len(body.data), cid))
        row.fixed("seq", k, "<u4")
        row.fixed("times", 0, "<u8")
        row.fixed("times", 1, "<u8")
        spans.append((len(row.data), len(row.data) + len(body.data)))
        row.embed(body)
    return _Layout(row, spans, starts)


_RAD_PER_UNIT = ax12.RAD_PER_UNIT
_RAD_S_PER_SPEED_UNIT = ax12.RAD_S_PER_SPEED_UNIT


@dataclass
class EncodedSteps:
    """Message records of consecutive steps, ready for a chunk: ``data`` their bytes;
    per channel (the four in the order given) the (log time, offset in ``data``) of each."""

    data: bytes
    log_times: np.ndarray  # (n,) ns
    offsets: np.ndarray  # (n, 4) byte offsets of each row's four records in data
    row_starts: list[int]  # offset of each row in data
    row_layouts: list[_Layout]

    def messages(self) -> list[tuple[int, int, int, int]]:
        """(topic index 0-3, start, end, row) of each message's serialized bytes in
        ``data``, in record order."""
        out = []
        for row, (at, layout) in enumerate(zip(self.row_starts, self.row_layouts, strict=True)):
            for k, (s, e) in enumerate(layout.message_spans):
                out.append((k, at + s, at + e, row))
        return out


class StepRecords:
    """Collects the per-step values of the four rig topics and encodes many steps at once.

    ``channels`` are the MCAP channel ids of signals, servos, EMG and control. Values are
    copied when added, so a caller may reuse its arrays.
    """

    def __init__(self, channels: tuple[int, int, int, int]) -> None:
        self.channels = channels
        self._layouts: dict[tuple, _Layout] = {}
        self._reset()

    def _reset(self) -> None:
        self.n = 0
        self._cap = 0
        self._ints: list[tuple[int, ...]] = []  # see _N_INTS; then log, publish, bus, list
        self._floats: list[tuple[float, ...]] = []  # commanded velocity (4), EMG rate
        self._servos = np.empty((0, 0, 12), dtype=np.int64)  # each step's ServoReadings
        self._seq0: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._shape: tuple | None = None
        self._raw = self._norm = self._act = self._emg = np.empty((0, 0))

    def add(
        self,
        seq: tuple[int, int, int, int],
        log_time_ns: int,
        publish_time_ns: int,
        step: int,
        signals: tuple[np.ndarray, np.ndarray, np.ndarray, bool, int],
        readings: Sequence[ServoReading],
        bus: tuple[int, int, int, int, int],
        emg: tuple[np.ndarray, int, int, float, tuple[str, ...]],
        control: tuple[int, tuple[int, ...], int, bool, Sequence[float], str, tuple[int, ...]],
    ) -> bool:
        """Keep one step (the values of :meth:`dynswitch.capture.recorder.Recorder.write_step`,
        ``bus`` as the five ``BusStatus`` values, ``seq`` the four topics' sequence numbers).
        Returns False (and keeps nothing) when the step's shape (EMG block, servo count, list
        length, channel names) differs from the steps kept: :meth:`take` those first."""
        raw, norm, activity, valid, status = signals
        samples, first_index, gap, rate_hz, names = emg
        selected, in_force, presses, switched, velocity, mode, timing = control
        n = self.n
        rows = getattr(readings, "rows", None)  # ServoReadings carry them as an array
        n_servos = len(readings) if rows is None else rows.shape[0]
        shape = (samples.shape, n_servos, len(in_force), names)
        if n == 0:
            self._shape = shape
            self._seq0 = seq
        elif shape != self._shape:
            return False
        if n == self._cap:
            self._grow(samples.shape, n_servos)
        self._raw[n] = raw
        self._norm[n] = norm
        self._act[n] = activity
        self._emg[n] = samples
        order = _ORDER_ENUMS.get(in_force)
        if order is None:
            order = _ORDER_ENUMS[in_force] = tuple(JOINT_ENUM[j] for j in in_force)
        period, lateness, compute, overruns = timing
        self._ints.append(
            (
                step, status, 1 if valid else 0, first_index, samples.shape[1], gap,
                JOINT_ENUM[selected], presses, 1 if switched else 0, MODES[mode],
                period, lateness if lateness >= 0 else lateness + (1 << 64), compute, overruns,
                log_time_ns, publish_time_ns,
            ) + bus + order
        )  # fmt: skip
        self._floats.append((*velocity, rate_hz))
        self._servos[n] = readings if rows is None else rows
        self.n = n + 1
        return True

    def _grow(self, emg_shape: tuple[int, ...], n_servos: int) -> None:
        cap = max(64, 2 * self._cap)
        n = self.n
        raw, norm, act, emg, servos = self._raw, self._norm, self._act, self._emg, self._servos
        self._servos = np.empty((cap, n_servos, 12), dtype=np.int64)
        self._raw = np.empty((cap, 32))
        self._norm = np.empty((cap, 32))
        self._act = np.empty((cap, 4))
        self._emg = np.empty((cap, *emg_shape), dtype="<f4")
        if n:
            self._raw[:n] = raw[:n]
            self._norm[:n] = norm[:n]
            self._act[:n] = act[:n]
            self._emg[:n] = emg[:n]
            self._servos[:n] = servos[:n]
        self._cap = cap

    def take(self) -> EncodedSteps | None:
        """Encode every step kept, in order, and forget them."""
        n = self.n
        if n == 0:
            return None
        (emg_shape, n_servos, n_order, names) = self._shape  # type: ignore[misc]
        ints = np.array(self._ints, dtype=np.uint64)
        floats = np.array(self._floats, dtype=np.float64)
        readings = self._servos[:n]
        servo_i = readings[:, :, _READING_ORDER]
        pos, speed, load = readings[:, :, 1], readings[:, :, 2], readings[:, :, 3]
        speed_s = np.where(speed & 1024, -(speed & 0x3FF), speed & 0x3FF)
        load_s = np.where(load & 1024, -(load & 0x3FF), load & 0x3FF)
        servo_f = np.empty((n, n_servos, 5))
        servo_f[:, :, 0] = (pos - ax12.CENTRE) * _RAD_PER_UNIT
        servo_f[:, :, 1] = speed_s * _RAD_S_PER_SPEED_UNIT
        servo_f[:, :, 2] = load_s / 1023.0
        servo_f[:, :, 3] = readings[:, :, 4] / 10.0
        servo_f[:, :, 4] = readings[:, :, 5]
        seq = (
            np.asarray(self._seq0, dtype=np.uint64)[None, :]
            + np.arange(n, dtype=np.uint64)[:, None]
        )
        sources = {
            "ints": ints,
            "raw": self._raw[:n],
            "norm": self._norm[:n],
            "act": self._act[:n],
            "servo_i": servo_i.reshape(n, -1),
            "servo_f": servo_f.reshape(n, -1),
            "bus": ints[:, _N_INTS + 2 : _N_INTS + 7],
            "emg": self._emg[:n].reshape(n, -1),
            "rate": floats[:, 4:5],
            "vel": floats[:, :4],
            "order": ints[:, _N_INTS + 7 :],
            "seq": seq,
            "times": ints[:, _N_INTS : _N_INTS + 2],
        }
        n_emg = math.prod(emg_shape)
        # every source's values as bytes, one row of them a step
        parts = [np.ascontiguousarray(sources[name], dtype=d) for name, d in _SOURCES]
        src = np.concatenate([a.view(np.uint8).reshape(n, -1) for a in parts], axis=1)
        bases = tuple(np.cumsum([0] + [a.shape[1] * a.itemsize for a in parts[:-1]]).tolist())
        # varint widths of every row; rows of equal widths share a layout
        varints = np.ascontiguousarray(ints[:, _VARINTS])
        widths = 1 + np.searchsorted(_LIMITS, varints, side="right")
        if n == 1 or not (widths[1:] != widths[:-1]).any():
            keys, which = widths[:1], np.zeros(n, dtype=np.intp)
        else:  # (a paced loop's timing varies in width from step to step)
            keys, which = np.unique(widths, axis=0, return_inverse=True)
            which = which.reshape(-1)
        layouts: list[_Layout] = []
        for w_row in keys:
            w = tuple(w_row.tolist())
            key = (w, n_servos, names, n_emg, n_order)
            layout = self._layouts.get(key)
            if layout is None:
                layout = self._layouts[key] = _layout(
                    dict(zip(_VARINTS, w, strict=True)),
                    self.channels,
                    n_servos,
                    names,
                    n_emg,
                    n_order,
                )
            layouts.append(layout)
        row_layouts = [layouts[u] for u in which.tolist()] if len(keys) > 1 else [layouts[0]] * n
        sizes = np.array([lay.size for lay in layouts])[which]
        starts = np.concatenate(([0], np.cumsum(sizes[:-1]))).astype(np.int64)
        record_starts = np.array([lay.record_starts for lay in layouts])[which]
        offsets = starts[:, None] + record_starts
        out = np.empty(int(sizes.sum()), dtype=np.uint8)
        fill = _fill_kernel()
        for u, layout in enumerate(layouts):
            rows = np.arange(n, dtype=np.int64) if len(keys) == 1 else np.flatnonzero(which == u)
            fill(
                out, starts, rows.astype(np.int64), layout.template, src, layout.fixed(bases),
                varints.view(np.int64), layout.var_slots,
            )  # fmt: skip
        data = out.tobytes()
        log_times = ints[:, _N_INTS].astype(np.int64)
        self._reset()
        return EncodedSteps(data, log_times, offsets, starts.tolist(), row_layouts)
