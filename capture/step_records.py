"""The four per-step messages (signals, servos, EMG block, control) of many steps, encoded
at once as the MCAP message records of a chunk.

Encoding each message as it is written costs about 30 us a step in Python (four encoders, four
record headers, four index entries), a third of a simulated step. Every field of these
messages has a fixed width except a few varints (step numbers, sample index, timing), so the
records of consecutive steps whose varints have the same widths share one byte layout: a row
of constants (keys, lengths, record headers) with holes for values. :class:`StepRecords`
keeps each step's values and, when asked (at the close of a chunk, or before any other
message), fills the holes of all its rows with a few numpy assignments into strided views
of one buffer (rows of other widths, as a paced loop's timing makes them, are encoded layout
by layout and put back in step order). The bytes are those of the per-message encoders in
``schemas/wire.py`` and ``capture/mcap_writer.py``, record for record
(``tests/test_step_records.py`` checks both against each other and against the protobuf
runtime).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain

import numpy as np

from ..schemas import common_pb2, control_pb2, emg_pb2, servos_pb2, signals_pb2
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
_SHIFTS = np.arange(0, 70, 7, dtype=np.uint64)
_LOW7 = np.uint64(0x7F)
_BYTE_INDEX = np.arange(10)
_ORDER_ENUMS: dict[tuple[int, ...], tuple[int, ...]] = {}

# the 12 values of a ServoReading, reordered to ServoState's fixed32 and bool fields
_READING_ORDER = [0, 7, 8, 1, 2, 3, 4, 5, 6, 9, 10, 11]  # id, goal, speed, pos .. ok


def _varint(value: int) -> bytes:
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _key(number: int, wire_type: int) -> bytes:
    return _varint((number << 3) | wire_type)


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


@dataclass(frozen=True)
class _Fill:
    """One numpy assignment: values ``source[:, first + i * group_step + j]`` (i < m, j < k)
    go to the row offset ``at + i * outer + j * inner``."""

    source: str
    dtype: str | None
    first: int
    m: int
    group_step: int
    k: int
    at: int
    outer: int
    inner: int
    width: int  # varint width (bytes)


def _plan(slots: list[tuple[str, int, int, str | None, int]]) -> list[_Fill]:
    """Group slots into as few strided assignments as the layout allows."""
    runs: list[list] = []  # [source, dtype, first col, k, at, inner, width]
    by_source: dict[tuple[str, str | None, int], list] = {}
    for s, c, at, d, w in slots:
        by_source.setdefault((s, d, w), []).append((c, at))
    for (s, d, w), cols in by_source.items():
        cols.sort(key=lambda c: c[1])  # in row order: a run is consecutive columns
        i = 0
        while i < len(cols):
            c0, at0 = cols[i]
            k, inner = 1, 0
            while i + k < len(cols) and cols[i + k][0] == c0 + k:
                step = cols[i + k][1] - cols[i + k - 1][1]
                if d is None or (inner and step != inner):
                    break  # varints one at a time: each is its own set of byte columns
                inner = step
                k += 1
            runs.append([s, d, c0, k, at0, inner, w])
            i += k
    # merge runs that repeat with one column step and one offset step (the four servos)
    runs.sort(key=lambda r: (r[0], str(r[1]), r[6], r[3], r[5], r[2]))
    out: list[_Fill] = []
    i = 0
    while i < len(runs):
        s, d, c0, k, at0, inner, w = runs[i]
        m, dc, da = 1, 0, 0
        while i + m < len(runs) and d is not None:
            nxt, prev = runs[i + m], runs[i + m - 1]
            if nxt[:2] != [s, d] or nxt[3] != k or nxt[5] != inner or nxt[6] != w:
                break
            ndc, nda = nxt[2] - prev[2], nxt[4] - prev[4]
            if ndc < k or (m > 1 and (ndc != dc or nda != da)):
                break
            dc, da = ndc, nda
            m += 1
        out.append(_Fill(s, d, c0, m, dc, k, at0, da, inner, w))
        i += m
    return out


class _Layout:
    """The byte layout of one row (four message records) and the assignments that fill it;
    ``message_spans`` are (start, end) of each message's data in the row."""

    def __init__(self, row: _Row, message_spans: list[tuple[int, int]], record_starts: list[int]):
        self.template = np.frombuffer(bytes(row.data), dtype=np.uint8)
        self.size = len(row.data)
        self.fills = _plan(row.slots)
        self.message_spans = message_spans
        self.record_starts = record_starts

    def encode(self, sources: dict[str, np.ndarray], n: int) -> np.ndarray:
        """-> (n, size) uint8: the rows of ``sources`` (each (n, columns))."""
        buf = np.tile(self.template, n)
        size = self.size
        for f in self.fills:
            src = sources[f.source]
            if f.dtype is None:  # a varint: its bytes, made for the whole run, (n, 10, 10)
                view = np.ndarray((n, f.width), np.uint8, buf, f.at, (size, 1))
                view[:] = src[:, f.first, : f.width]
                continue
            itemsize = np.dtype(f.dtype).itemsize
            if f.m == 1:
                view = np.ndarray((n, f.k), f.dtype, buf, f.at, (size, f.inner or itemsize))
                view[:] = src[:, f.first : f.first + f.k]
            else:
                view = np.ndarray(
                    (n, f.m, f.k), f.dtype, buf, f.at, (size, f.outer, f.inner or itemsize)
                )
                cols = src[:, f.first : f.first + (f.m - 1) * f.group_step + f.k]
                strided = np.lib.stride_tricks.as_strided(
                    cols,
                    (n, f.m, f.k),
                    (cols.strides[0], f.group_step * cols.strides[1], cols.strides[1]),
                    writeable=False,
                )
                view[:] = strided
        return buf.reshape(n, size)


def _signals_row(widths: dict[int, int]) -> _Row:
    fs = _fields(signals_pb2.Signals.DESCRIPTOR)
    ss = sorted(f.number for f in signals_pb2.SignalSet.DESCRIPTOR.fields)
    jv = sorted(f.number for f in common_pb2.JointValues.DESCRIPTOR.fields)
    r = _Row()
    r.const(_key(fs["step"], 0))
    r.varint(_STEP, widths[_STEP])
    for name, source in (("raw", "raw"), ("normalised", "norm")):
        body = _Row()
        for col, number in enumerate(ss):
            body.const(_key(number, 1))
            body.fixed(source, col, "<f8")
        r.const(_key(fs[name], 2) + _varint(len(body.data)))
        r.embed(body)
    body = _Row()
    for col, number in enumerate(jv):
        body.const(_key(number, 1))
        body.fixed("act", col, "<f8")
    r.const(_key(fs["activity"], 2) + _varint(len(body.data)))
    r.embed(body)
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
        r.const(_key(fs["servos"], 2) + _varint(len(body.data)))
        r.embed(body)
    body = _Row()
    for col, f in enumerate(sorted(bus.fields, key=lambda f: f.number)):
        if f.type == f.TYPE_BOOL:
            body.const(_key(f.number, 0))
            body.fixed("bus", col, "u1")
        else:
            body.const(_key(f.number, 5))
            body.fixed("bus", col, "<u4")
    r.const(_key(fs["bus"], 2) + _varint(len(body.data)))
    r.embed(body)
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
    body = _Row()
    for col, number in enumerate(jv):
        body.const(_key(number, 1))
        body.fixed("vel", col, "<f8")
    r.const(_key(fs["commanded_velocity_rad_s"], 2) + _varint(len(body.data)))
    r.embed(body)
    r.const(_key(fs["mode"], 0))
    r.fixed("ints", _MODE, "u1")
    body = _Row()
    for name, col in (
        ("period_ns", _PERIOD), ("lateness_ns", _LATENESS), ("compute_ns", _COMPUTE),
        ("overruns", _OVERRUNS),
    ):  # fmt: skip
        body.const(_key(ts[name], 0))
        body.varint(col, widths[col])
    r.const(_key(fs["timing"], 2) + _varint(len(body.data)))
    r.embed(body)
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
        self._readings: list[ServoReading] = []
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
        shape = (samples.shape, len(readings), len(in_force), names)
        if n == 0:
            self._shape = shape
            self._seq0 = seq
        elif shape != self._shape:
            return False
        if n == self._cap:
            self._grow(samples.shape)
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
        self._readings += readings
        self.n = n + 1
        return True

    def _grow(self, emg_shape: tuple[int, ...]) -> None:
        cap = max(64, 2 * self._cap)
        n = self.n
        raw, norm, act, emg = self._raw, self._norm, self._act, self._emg
        self._raw = np.empty((cap, 32))
        self._norm = np.empty((cap, 32))
        self._act = np.empty((cap, 4))
        self._emg = np.empty((cap, *emg_shape), dtype="<f4")
        if n:
            self._raw[:n] = raw[:n]
            self._norm[:n] = norm[:n]
            self._act[:n] = act[:n]
            self._emg[:n] = emg[:n]
        self._cap = cap

    def take(self) -> EncodedSteps | None:
        """Encode every step kept, in order, and forget them."""
        n = self.n
        if n == 0:
            return None
        (emg_shape, n_servos, n_order, names) = self._shape  # type: ignore[misc]
        ints = np.array(self._ints, dtype=np.uint64)
        floats = np.array(self._floats, dtype=np.float64)
        readings = np.fromiter(
            chain.from_iterable(self._readings), dtype=np.int64, count=n * n_servos * 12
        ).reshape(n, n_servos, 12)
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
        n_emg = int(np.prod(emg_shape))
        # varint widths and bytes of every row; rows of equal widths share a layout
        varints = ints[:, _VARINTS]
        widths = 1 + np.searchsorted(_LIMITS, varints, side="right")
        w_max = int(widths.max())
        var = ((varints[:, :, None] >> _SHIFTS[:w_max]) & _LOW7).astype(np.uint8)
        var |= (_BYTE_INDEX[:w_max] < (widths - 1)[:, :, None]).view(np.uint8) << 7
        sources["var"] = var
        if n == 1 or not (widths[1:] != widths[:-1]).any():
            keys, which = widths[:1], np.zeros(n, dtype=np.intp)
        else:  # (a paced loop's timing varies in width from step to step)
            keys, which = np.unique(widths, axis=0, return_inverse=True)
            which = which.reshape(-1)
        layouts: list[_Layout] = []
        encoded: list[np.ndarray] = []  # the rows of each layout, (rows, size)
        for u, w_row in enumerate(keys):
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
            if len(keys) == 1:
                part, m = sources, n
            else:
                rows_of = np.flatnonzero(which == u)
                part, m = {k: v[rows_of] for k, v in sources.items()}, len(rows_of)
            layouts.append(layout)
            encoded.append(layout.encode(part, m))
        row_layouts = [layouts[u] for u in which.tolist()] if len(keys) > 1 else [layouts[0]] * n
        sizes = np.array([lay.size for lay in layouts])[which]
        starts = np.concatenate(([0], np.cumsum(sizes[:-1])))
        record_starts = np.array([lay.record_starts for lay in layouts])[which]
        offsets = starts[:, None] + record_starts
        if len(keys) == 1:
            data = encoded[0].tobytes()
        else:  # the rows back in step order
            whole = [rows.tobytes() for rows in encoded]
            taken = [0] * len(keys)
            pieces = []
            for u in which.tolist():
                size = layouts[u].size
                at = taken[u]
                pieces.append(whole[u][at : at + size])
                taken[u] = at + size
            data = b"".join(pieces)
        log_times = ints[:, _N_INTS].astype(np.int64)
        self._reset()
        return EncodedSteps(data, log_times, offsets, starts.tolist(), row_layouts)
