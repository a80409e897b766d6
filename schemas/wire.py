"""Fast protobuf encoders for the per-step messages (signals, servos, EMG, control).

``Signals`` (68 doubles) dominates the recorder's cost when built field by field through the
protobuf runtime (about 2.5x slower, measured). This encoder writes the same message straight
to the protobuf wire format from precomputed layouts: every field is written, zeros included
(valid proto3: a parser reads an explicit zero like an absent field), in field-number order.
Any protobuf decoder reads the bytes back to the message the protobuf runtime would build;
``tests/schemas/test_schemas.py`` checks that on random values.
"""

from __future__ import annotations

import struct

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from . import common_pb2, control_pb2, emg_pb2, servos_pb2, signals_pb2

_WIRE_VARINT = 0
_WIRE_FIXED64 = 1
_WIRE_LEN = 2


def key(number: int, wire_type: int) -> bytes:
    """A field's tag: its number and wire type, as a varint."""
    return varint((number << 3) | wire_type)


def varint(value: int) -> bytes:
    """Unsigned LEB128 varint of a non-negative int."""
    if value < 0x80:
        return bytes((value,))
    if value < 0x4000:  # step numbers of a trial: two bytes, written out
        return bytes(((value & 0x7F) | 0x80, value >> 7))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


class _DoubleRun:
    """A run of consecutive double fields written from one float64 vector.

    The bytes live in one prepared buffer (each field's key, then room for its value); a call
    copies the values into strided float64 views of that buffer and returns its bytes, two
    numpy calls per key width instead of building records.
    """

    def __init__(self, numbers: list[int]) -> None:
        keys = [key(n, _WIRE_FIXED64) for n in numbers]
        self._buf = np.frombuffer(bytearray(sum(len(k) + 8 for k in keys)), dtype=np.uint8)
        # one view per run of keys of the same width: (values slice, float64 view)
        self._views: list[tuple[slice, np.ndarray]] = []
        at = 0
        start = 0
        while start < len(keys):
            width = len(keys[start])
            stop = start
            while stop < len(keys) and len(keys[stop]) == width:
                self._buf[at : at + width] = list(keys[stop])
                at += width + 8
                stop += 1
            first = at - (stop - start) * (width + 8)
            view = np.ndarray(
                (stop - start,), "<f8", self._buf, first + width, (width + 8,)
            )  # unaligned views: numpy copies into them byte-wise where it must
            self._views.append((slice(start, stop), view))
            start = stop

    def encode(self, values: np.ndarray) -> bytes:
        for sl, view in self._views:
            view[:] = values[sl]
        return self._buf.tobytes()


_SIGNAL_SET = _DoubleRun([f.number for f in signals_pb2.SignalSet.DESCRIPTOR.fields])
_JOINT_VALUES = _DoubleRun([f.number for f in common_pb2.JointValues.DESCRIPTOR.fields])
_F = signals_pb2.Signals.DESCRIPTOR.fields_by_name
assert [f.number for f in signals_pb2.SignalSet.DESCRIPTOR.fields] == list(range(1, 33))


_SIGNAL_SET_SIZE = len(_SIGNAL_SET.encode(np.zeros(32)))
_JOINT_VALUES_SIZE = len(_JOINT_VALUES.encode(np.zeros(4)))
_SIG_STEP = key(_F["step"].number, _WIRE_VARINT)
_SIG_RAW = key(_F["raw"].number, _WIRE_LEN) + varint(_SIGNAL_SET_SIZE)
_SIG_NORM = key(_F["normalised"].number, _WIRE_LEN) + varint(_SIGNAL_SET_SIZE)
_SIG_ACT = key(_F["activity"].number, _WIRE_LEN) + varint(_JOINT_VALUES_SIZE)
_SIG_VALID = (
    key(_F["valid"].number, _WIRE_VARINT) + b"\x00",
    key(_F["valid"].number, _WIRE_VARINT) + b"\x01",
)
_SIG_STATUS = key(_F["status"].number, _WIRE_VARINT)


def encode_signals(
    step: int, raw: np.ndarray, norm: np.ndarray, activity: np.ndarray, valid: bool, status: int
) -> bytes:
    """Serialized ``dynswitch.v1.Signals``; arrays are float64 (32,), (32,), (4,)."""
    return b"".join(
        (
            _SIG_STEP, varint(step),
            _SIG_RAW, _SIGNAL_SET.encode(raw),
            _SIG_NORM, _SIGNAL_SET.encode(norm),
            _SIG_ACT, _JOINT_VALUES.encode(activity),
            _SIG_VALID[1 if valid else 0],
            _SIG_STATUS, varint(status),
        )
    )  # fmt: skip


# -- messages whose every field has a fixed width: one struct call each --------------------

_FIXED_CHAR = {
    FieldDescriptor.TYPE_DOUBLE: ("d", _WIRE_FIXED64),
    FieldDescriptor.TYPE_FIXED32: ("I", 5),
    FieldDescriptor.TYPE_BOOL: ("B", _WIRE_VARINT),
    FieldDescriptor.TYPE_ENUM: ("B", _WIRE_VARINT),  # values below 128: one varint byte
}


def _fixed_fields(descriptor) -> list[tuple[bytes, str]]:  # noqa: ANN001
    """(key bytes, struct char) of each field, in field-number order."""
    out = []
    for f in sorted(descriptor.fields, key=lambda f: f.number):
        char, wire_type = _FIXED_CHAR[f.type]
        out.append((key(f.number, wire_type), char))
    return out


def _body_size(fields: list[tuple[bytes, str]]) -> int:
    return sum(len(k) + struct.calcsize("<" + c) for k, c in fields)


class _FixedMessage:
    """A message of fixed-width fields (and repeated fixed sub-messages) packed by one
    ``struct.Struct``: constant bytes (keys, and sub-message keys and lengths) alternate with
    values, so a call only fills the value slots of a prepared argument list."""

    def __init__(self, parts: list[tuple[bytes, str]]) -> None:
        # merge each run of constants into the key before the next value
        consts: list[bytes] = []
        chars: list[str] = []
        pending = b""
        for const, char in parts:
            pending += const
            if char:
                consts.append(pending)
                chars.append(char)
                pending = b""
        self._tail = pending
        self._struct = struct.Struct(
            "<" + "".join(f"{len(k)}s{c}" for k, c in zip(consts, chars, strict=True))
        )
        self._template: list[object] = []
        for k in consts:
            self._template += [k, 0]

    def pack(self, values: list) -> bytes:
        args = self._template.copy()
        args[1::2] = values
        return self._struct.pack(*args) + self._tail


def _servos_layout(n_servos: int) -> _FixedMessage:
    state = _fixed_fields(servos_pb2.ServoState.DESCRIPTOR)
    bus = _fixed_fields(servos_pb2.BusStatus.DESCRIPTOR)
    fs = servos_pb2.Servos.DESCRIPTOR.fields_by_name
    parts: list[tuple[bytes, str]] = []
    for _ in range(n_servos):
        parts.append((key(fs["servos"].number, _WIRE_LEN) + varint(_body_size(state)), ""))
        parts += state
    parts.append((key(fs["bus"].number, _WIRE_LEN) + varint(_body_size(bus)), ""))
    parts += bus
    return _FixedMessage(parts)


_SERVOS = {4: _servos_layout(4)}
_SERVOS_STEP_KEY = key(servos_pb2.Servos.DESCRIPTOR.fields_by_name["step"].number, _WIRE_VARINT)
SERVO_STATE_FIELDS = tuple(
    f.name for f in sorted(servos_pb2.ServoState.DESCRIPTOR.fields, key=lambda f: f.number)
)
"""The order of the 18 values of each servo given to :func:`encode_servos`."""


def encode_servos(step: int, states: list[tuple], bus: tuple) -> bytes:
    """Serialized ``dynswitch.v1.Servos``: ``states`` holds one tuple of the 18 field values
    per servo (in ``SERVO_STATE_FIELDS`` order), ``bus`` the 5 of ``BusStatus``."""
    layout = _SERVOS.get(len(states))
    if layout is None:
        layout = _SERVOS[len(states)] = _servos_layout(len(states))
    values: list = []
    for s in states:
        values += s
    values += bus
    return _SERVOS_STEP_KEY + varint(step) + layout.pack(values)


_E = emg_pb2.EmgBlock.DESCRIPTOR.fields_by_name
_EMG_KEYS = {n: key(_E[n].number, w) for n, w in (
    ("step", _WIRE_VARINT), ("first_sample_index", _WIRE_VARINT),
    ("sample_rate_hz", _WIRE_FIXED64), ("samples_per_channel", _WIRE_VARINT),
    ("samples", _WIRE_LEN), ("gap_samples", _WIRE_VARINT),
)}  # fmt: skip
_EMG_NAMES: dict[tuple[str, ...], bytes] = {}
_DOUBLE = struct.Struct("<d")


def encode_emg_block(
    step: int,
    first_sample_index: int,
    sample_rate_hz: float,
    channel_names: tuple[str, ...],
    samples: np.ndarray,
    gap_samples: int,
) -> bytes:
    """Serialized ``dynswitch.v1.EmgBlock`` from (channels, n) samples (stored as float32,
    channel-major, packed)."""
    names = _EMG_NAMES.get(channel_names)
    if names is None:
        tag = key(_E["channel_names"].number, _WIRE_LEN)
        names = b"".join(tag + varint(len(b)) + b for b in (n.encode() for n in channel_names))
        _EMG_NAMES[channel_names] = names
    data = np.ascontiguousarray(samples, dtype="<f4").tobytes()
    k = _EMG_KEYS
    return b"".join((
        k["step"], varint(step),
        k["first_sample_index"], varint(first_sample_index),
        k["sample_rate_hz"], _DOUBLE.pack(sample_rate_hz),
        names,
        k["samples_per_channel"], varint(samples.shape[1]),
        k["samples"], varint(len(data)), data,
        k["gap_samples"], varint(gap_samples),
    ))  # fmt: skip


_C = control_pb2.Control.DESCRIPTOR.fields_by_name
_T = control_pb2.LoopTiming.DESCRIPTOR.fields_by_name
_CTL = {n: key(_C[n].number, w) for n, w in (
    ("step", _WIRE_VARINT), ("selected_joint", _WIRE_VARINT), ("switching_order", _WIRE_LEN),
    ("switch_presses", _WIRE_VARINT), ("switched", _WIRE_VARINT),
    ("commanded_velocity_rad_s", _WIRE_LEN), ("mode", _WIRE_VARINT), ("timing", _WIRE_LEN),
)}  # fmt: skip
_TIMING = [key(_T[n].number, _WIRE_VARINT) for n in
           ("period_ns", "lateness_ns", "compute_ns", "overruns")]  # fmt: skip
_VELOCITY_HEAD = _CTL["commanded_velocity_rad_s"] + varint(_JOINT_VALUES_SIZE)
_TIMING_SEEN: dict[tuple[int, int, int, int], bytes] = {}


def encode_control(
    step: int,
    selected_joint: int,
    switching_order: tuple[int, ...],
    switch_presses: int,
    switched: bool,
    velocity: np.ndarray,
    mode: int,
    timing: tuple[int, int, int, int],
) -> bytes:
    """Serialized ``dynswitch.v1.Control``. Joints and mode are enum values (below 128);
    ``timing`` is (period_ns, lateness_ns (may be negative), compute_ns, overruns)."""
    t = _TIMING_SEEN.get(timing)
    if t is None:
        t = b"".join(
            k + varint(v if v >= 0 else v + (1 << 64))  # int64 in two's complement, 10 bytes
            for k, v in zip(_TIMING, timing, strict=True)
        )
        if len(_TIMING_SEEN) > 64:  # paced loops rarely repeat; unpaced ones always do
            _TIMING_SEEN.clear()
        _TIMING_SEEN[timing] = t
    return b"".join((
        _CTL["step"], varint(step),
        _CTL["selected_joint"], bytes((selected_joint,)),
        _CTL["switching_order"], varint(len(switching_order)), bytes(switching_order),
        _CTL["switch_presses"], varint(switch_presses),
        _CTL["switched"], b"\x01" if switched else b"\x00",
        _VELOCITY_HEAD, _JOINT_VALUES.encode(velocity),
        _CTL["mode"], bytes((mode,)),
        _CTL["timing"], varint(len(t)), t,
    ))  # fmt: skip
