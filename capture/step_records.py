"""The four per-step messages (signals, servos, EMG block, control) of many steps, encoded
at once as the MCAP message records of a chunk.

Encoding each message as it is written costs about 30 us a step in Python (four encoders, four
record headers, four index entries), a third of a simulated step. Every field of these
messages has a fixed width except a few varints (step numbers, sample index, timing), so the
records of consecutive steps whose varints have the same widths share one byte layout: a row
of constants (keys, lengths, record headers) with holes for values. :class:`StepRecords`
writes each step's values, as they come, into a row of one byte matrix (every source at its
place, through typed views: the "source bytes"), and when asked (at the close of a chunk, or
before any other message) copies the constants into all rows at once and fills their holes
from the source bytes with one compiled kernel, straight into the chunk's bytes in step order
(rows of other widths, as a paced loop's timing makes them, are filled layout by layout,
each at its own place). The bytes are those of the per-message encoders in
``schemas/wire.py`` and ``capture/mcap_writer.py``, record for record
(``tests/capture/test_step_records.py`` checks both against each other and against the protobuf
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

from ..schemas import ax12, common_pb2, control_pb2, emg_pb2, servos_pb2, signals_pb2
from ..schemas.wire import key as _key
from ..schemas.wire import varint as _varint
from .devices.interfaces import ServoReading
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
_VARINT_COLUMNS = np.array(_VARINTS, dtype=np.int64)
_ORDER_ENUMS: dict[tuple[int, ...], tuple[int, ...]] = {}

# the column of a ServoReading (its 12 values) of each of ServoState's fixed32 and bool fields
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


# Where each per-row source of the slots lives in a row of the source bytes: every value a
# step keeps is written straight into one byte matrix (one row a step) through typed views,
# so a chunk's encoding needs no gathering. Eight-byte sources come first, so every view is
# aligned. A slot takes the first (little-endian, low) bytes of its source's element, which
# for every slot is the value the slot's own type holds: the bus values, the list in force
# and the times are columns of the integers, the servo ids and registers the readings' own
# int64 columns.
_ALIASES = {"times": _N_INTS, "bus": _N_INTS + 2, "order": _N_INTS + 7}


def _placement(n_servos: int, n_emg: int, n_order: int) -> dict[str, tuple[int, int, int]]:
    """(byte offset in a row, element size, columns) of each source, and ``"_width"``."""
    n_ints = _N_INTS + 7 + n_order  # the integers, log and publish time, bus, list in force
    out: dict[str, tuple[int, int, int]] = {}
    at = 0
    for name, size, cols in (
        ("ints", 8, n_ints), ("raw", 8, 32), ("norm", 8, 32), ("act", 8, 4), ("vel", 8, 4),
        ("rate", 8, 1), ("servo_f", 8, 5 * n_servos), ("servo", 8, 12 * n_servos),
        ("seq", 4, 4), ("emg", 4, n_emg),
    ):  # fmt: skip
        out[name] = (at, size, cols)
        at += size * cols
    for name, col in _ALIASES.items():
        out[name] = (col * 8, 8, 0)
    out["_width"] = (0, 0, -(-at // 8) * 8)
    return out


_FILL_SIGNATURE = (
    "void(uint8[::1], int64[::1], int64[::1], uint8[::1], uint8[:, ::1], int64[:, ::1],"
    " int64[:, ::1], int64[:, ::1], boolean)"
)
_KEEP_SIGNATURE = (
    "boolean(int64, float64[::1], float64[::1], float64[::1], float64[:, ::1], int64[:, ::1],"
    " float64[:, :], float64[:, :], float64[:, :], float32[:, :, :], int64[:, :, :])"
)
_PREPARE_SIGNATURE = (
    "boolean(int64[:, :], float64[:, :], uint32[:, :], int64[::1], int64[:, :], int64[::1],"
    " int64[:, ::1], int64[:, ::1], float64, float64)"
)


def _fill_rows(out, starts, rows, template, src, fixed, var, var_slots, with_template):  # noqa: ANN001, ANN202, E501
    """Rows ``rows`` of one layout into ``out`` at ``starts[row]``: the template (unless the
    caller has laid it already), then each fixed slot (at, offset in the row's source
    bytes, bytes) and each varint slot (at, column of ``var``, width in bytes: 7 bits a
    byte, the high bit on all but the last).

    ``var`` holds the uint64 varint values as int64 (the same bits): a shift by 7 is made
    logical by clearing the 7 bits an arithmetic shift copies in. (Loops, not slices and
    unsigned scalars: they take several times as long to compile.)"""
    size = template.shape[0]
    for i in range(rows.shape[0]):
        r = rows[i]
        o = starts[r]
        if with_template:
            for b in range(size):
                out[o + b] = template[b]
        row = src[r]
        for s in range(fixed.shape[0]):
            at = o + fixed[s, 0]
            off = fixed[s, 1]
            w = fixed[s, 2]
            if w == 8:  # a double or a 64-bit integer, most slots
                out[at] = row[off]
                out[at + 1] = row[off + 1]
                out[at + 2] = row[off + 2]
                out[at + 3] = row[off + 3]
                out[at + 4] = row[off + 4]
                out[at + 5] = row[off + 5]
                out[at + 6] = row[off + 6]
                out[at + 7] = row[off + 7]
            else:
                for b in range(w):
                    out[at + b] = row[off + b]
        for s in range(var_slots.shape[0]):
            at = o + var_slots[s, 0]
            v = var[r, var_slots[s, 1]]
            w = var_slots[s, 2]
            for b in range(w - 1):
                out[at + b] = (v & 0x7F) | 0x80
                v = (v >> 7) & 0x01FFFFFFFFFFFFFF
            out[at + w - 1] = v & 0x7F


def _keep_row(n, raw, norm, act, emg, servo, raw_v, norm_v, act_v, emg_v, servo_v):  # noqa: ANN001, ANN202, E501
    """One step's arrays into row ``n`` of their views of the source bytes (the EMG block
    rounded to float32, as numpy's assignment rounds it). Returns False, writing nothing,
    when a shape is not its view's."""
    if (
        raw.shape[0] != raw_v.shape[1]
        or norm.shape[0] != norm_v.shape[1]
        or act.shape[0] != act_v.shape[1]
        or emg.shape[0] != emg_v.shape[1]
        or emg.shape[1] != emg_v.shape[2]
        or servo.shape[0] != servo_v.shape[1]
        or servo.shape[1] != servo_v.shape[2]
    ):
        return False
    for i in range(raw.shape[0]):
        raw_v[n, i] = raw[i]
        norm_v[n, i] = norm[i]
    for i in range(act.shape[0]):
        act_v[n, i] = act[i]
    for c in range(emg.shape[0]):
        for i in range(emg.shape[1]):
            emg_v[n, c, i] = emg[c, i]
    for j in range(servo.shape[0]):
        for k in range(servo.shape[1]):
            servo_v[n, j, k] = servo[j, k]
    return True


def _prepare_rows(servo, servo_f, seq, seq0, ints, var_cols, var, widths, rad_unit, rad_s_unit):  # noqa: ANN001, ANN202, E501
    """The values of each row computed at encoding: the servos' doubles from their registers
    (position and speed in radians, load as a fraction, volts, degrees), the four sequence
    numbers, and the varint columns of ``ints`` (as int64, the same bits) with the width of
    each in bytes. Returns whether every row's widths equal the first row's.

    The arithmetic is numpy's, operation for operation (int64 then float64), so the bytes
    are those of the per-message encoders."""
    n = servo.shape[0]
    n_servos = servo.shape[1] // 12
    for r in range(n):
        for j in range(n_servos):
            b = 12 * j
            pos = servo[r, b + 1]
            speed = servo[r, b + 2]
            load = servo[r, b + 3]
            speed_s = -(speed & 0x3FF) if speed & 1024 else speed & 0x3FF
            load_s = -(load & 0x3FF) if load & 1024 else load & 0x3FF
            servo_f[r, 5 * j] = (pos - 512) * rad_unit
            servo_f[r, 5 * j + 1] = speed_s * rad_s_unit
            servo_f[r, 5 * j + 2] = load_s / 1023.0
            servo_f[r, 5 * j + 3] = servo[r, b + 4] / 10.0
            servo_f[r, 5 * j + 4] = servo[r, b + 5]
        for k in range(4):
            seq[r, k] = seq0[k] + r
    same = True
    for r in range(n):
        for c in range(var_cols.shape[0]):
            v = ints[r, var_cols[c]]
            var[r, c] = v
            w = 1
            v = (v >> 7) & 0x01FFFFFFFFFFFFFF
            while v != 0:
                w += 1
                v = (v >> 7) & 0x01FFFFFFFFFFFFFF
            widths[r, c] = w
            if widths[r, c] != widths[0, c]:
                same = False
    return same


@functools.cache
def _keep_kernel() -> Callable[..., None]:
    """:func:`_keep_row` compiled (or loaded from numba's cache) at its first use."""
    return njit(_KEEP_SIGNATURE, cache=True)(_keep_row)


@functools.cache
def _prepare_kernel() -> Callable[..., bool]:
    """:func:`_prepare_rows` compiled (or loaded from numba's cache) at its first use."""
    return njit(_PREPARE_SIGNATURE, cache=True)(_prepare_rows)


@functools.cache
def _fill_kernel() -> Callable[..., None]:
    """:func:`_fill_rows` compiled (or loaded from numba's cache) at its first use."""
    return njit(_FILL_SIGNATURE, cache=True)(_fill_rows)


class _Layout:
    """The byte layout of one row (four message records) and its slots; ``message_spans``
    are (start, end) of each message's data in the row; ``fixed`` is (at, offset in the row's
    source bytes, bytes) of each fixed slot, the sources placed as ``placement`` says."""

    def __init__(
        self,
        row: _Row,
        message_spans: list[tuple[int, int]],
        record_starts: list[int],
        placement: dict[str, tuple[int, int, int]],
    ) -> None:
        self.template = np.frombuffer(bytes(row.data), dtype=np.uint8).copy()
        self.size = len(row.data)
        self.slots = row.slots
        self.message_spans = message_spans
        self.record_starts = record_starts
        self.var_slots = np.array(
            [(at, col, w) for src, col, at, _, w in row.slots if src == "var"], dtype=np.int64
        ).reshape(-1, 3)
        rows: list[list[int]] = []
        for src, col, at, _, w in sorted(self.slots, key=lambda slot: slot[2]):
            if src != "var":
                base, size, _cols = placement[src]
                off = base + col * size
                if rows and rows[-1][0] + rows[-1][2] == at and rows[-1][1] + rows[-1][2] == off:
                    rows[-1][2] += w  # adjacent in the row and in the source: one copy
                else:
                    rows.append([at, off, w])
        self.fixed = np.array(rows, dtype=np.int64).reshape(-1, 3)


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
                body.fixed("servo", j * 12 + _READING_ORDER[ints.index(f.name)], "u1")
            else:  # fixed32
                body.const(_key(f.number, 5))
                body.fixed("servo", j * 12 + _READING_ORDER[ints.index(f.name)], "<u4")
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


@functools.lru_cache(maxsize=256)
def _layout(
    widths: tuple[int, ...],
    channels: tuple[int, int, int, int],
    n_servos: int,
    names: tuple[str, ...],
    n_emg: int,
    n_order: int,
) -> _Layout:
    """The layout of a row of the given varint widths (one per ``_VARINTS`` column) and
    shape; layouts are shared by every recorder of the process (each trial's recorder would
    otherwise build the same few again)."""
    widths = dict(zip(_VARINTS, widths, strict=True))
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
    return _Layout(row, spans, starts, _placement(n_servos, n_emg, n_order))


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
        self._shape: tuple | None = None
        self._cap = 0
        # compiled (or loaded from the cache) now, as the recorder opens: not when the first
        # chunk closes, inside a loop that may be running at real time
        self._keep, self._prepare, self._fill = _keep_kernel(), _prepare_kernel(), _fill_kernel()
        self._reset()

    def _reset(self) -> None:
        self.n = 0
        self._ints: list[tuple[int, ...]] = []  # see _N_INTS; then log, publish, bus, list
        self._floats: list[tuple[float, ...]] = []  # commanded velocity (4), EMG rate
        self._seq0 = np.zeros(4, dtype=np.int64)

    def _allocate(self, cap: int) -> None:
        """Room for ``cap`` rows of the source bytes of the current shape, and a typed view
        of each source; the rows kept so far are carried over."""
        emg_shape, n_servos, n_order, _names = self._shape  # type: ignore[misc]
        place = _placement(n_servos, math.prod(emg_shape), n_order)
        src = np.zeros((cap, place["_width"][2]), dtype=np.uint8)
        if self.n:
            src[: self.n] = self._src[: self.n]
        self._src, self._cap = src, cap

        def view(name: str, dtype: str, cols: int | None = None) -> np.ndarray:
            base, size, n = place[name]
            return src[:, base : base + size * (n if cols is None else cols)].view(dtype)

        self._ints_v = view("ints", "<u8")
        self._ints_i = self._ints_v.view(np.int64)
        self._raw = view("raw", "<f8")
        self._norm = view("norm", "<f8")
        self._act = view("act", "<f8")
        self._floats_v = view("vel", "<f8", 5)  # velocity, then the rate beside it
        self._servo_f = view("servo_f", "<f8")
        self._servo = view("servo", "<i8").reshape(cap, n_servos, 12)
        self._seq = view("seq", "<u4")
        self._emg = view("emg", "<f4").reshape(cap, *emg_shape)

    def add(
        self,
        seq: tuple[int, int, int, int] | None,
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
        ``bus`` as the five ``BusStatus`` values, ``seq`` the four topics' sequence numbers,
        needed for the first step kept only: the others' follow on).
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
            if seq is None:
                raise ValueError("the first step kept needs its sequence numbers")
            if shape != self._shape:
                self._shape = shape
                self._allocate(64)
            self._seq0[:] = seq
        elif shape != self._shape:
            return False
        if n == self._cap:
            self._allocate(2 * self._cap)
        try:  # the arrays as the loop makes them (float64, int64, C order): in one call
            kept = rows is not None and self._keep(
                n, raw, norm, activity, samples, rows, self._raw, self._norm, self._act,
                self._emg, self._servo,
            )  # fmt: skip
        except TypeError:  # (other types or layouts: the kernel checks them before it runs)
            kept = False
        if not kept:
            self._raw[n] = raw
            self._norm[n] = norm
            self._act[n] = activity
            self._emg[n] = samples
            self._servo[n] = readings if rows is None else rows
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
        self.n = n + 1
        return True

    def take(self) -> EncodedSteps | None:
        """Encode every step kept, in order, and forget them."""
        n = self.n
        if n == 0:
            return None
        emg_shape, n_servos, n_order, names = self._shape  # type: ignore[misc]
        n_emg = math.prod(emg_shape)
        self._ints_v[:n] = self._ints
        self._floats_v[:n] = self._floats
        var = np.empty((n, len(_VARINTS)), dtype=np.int64)
        widths = np.empty((n, len(_VARINTS)), dtype=np.int64)
        same = self._prepare(
            self._servo[:n].reshape(n, -1), self._servo_f[:n], self._seq[:n], self._seq0,
            self._ints_i[:n], _VARINT_COLUMNS, var, widths, _RAD_PER_UNIT, _RAD_S_PER_SPEED_UNIT,
        )  # fmt: skip
        # rows of equal varint widths share a layout
        if same:
            keys = widths[:1]
        else:  # (a paced loop's timing varies in width from step to step)
            keys, which = np.unique(widths, axis=0, return_inverse=True)
            which = which.reshape(-1)
        layouts: list[_Layout] = []
        for w_row in keys:
            w = tuple(w_row.tolist())
            layouts.append(_layout(w, self.channels, n_servos, names, n_emg, n_order))
        fill = self._fill
        src = self._src[:n]
        if same:
            layout = layouts[0]
            starts = np.arange(0, n * layout.size, layout.size, dtype=np.int64)
            offsets = starts[:, None] + np.array(layout.record_starts, dtype=np.int64)
            out = np.empty((n, layout.size), dtype=np.uint8)
            out[:] = layout.template  # every row's constants in one copy, then the slots
            out = out.reshape(-1)
            fill(out, starts, np.arange(n, dtype=np.int64), layout.template, src, layout.fixed,
                 var, layout.var_slots, False)  # fmt: skip
            row_layouts = [layout] * n
        else:
            sizes = np.array([lay.size for lay in layouts])[which]
            starts = np.concatenate(([0], np.cumsum(sizes[:-1]))).astype(np.int64)
            offsets = starts[:, None] + np.array([lay.record_starts for lay in layouts])[which]
            out = np.empty(int(sizes.sum()), dtype=np.uint8)
            for u, layout in enumerate(layouts):
                rows = np.flatnonzero(which == u).astype(np.int64)
                fill(out, starts, rows, layout.template, src, layout.fixed, var,
                     layout.var_slots, True)  # fmt: skip
            row_layouts = [layouts[u] for u in which.tolist()]
        data = out.tobytes()
        log_times = self._ints_i[:n, _N_INTS].copy()
        self._reset()
        return EncodedSteps(data, log_times, offsets, starts.tolist(), row_layouts)
