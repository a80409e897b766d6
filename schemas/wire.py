"""A fast protobuf encoder for the largest per-step message, ``Signals``.

``Signals`` (68 doubles) dominates the recorder's cost when built field by field through the
protobuf runtime (about 2.5x slower, measured). This encoder writes the same message straight
to the protobuf wire format from precomputed layouts: every field is written, zeros included
(valid proto3: a parser reads an explicit zero like an absent field), in field-number order.
Any protobuf decoder reads the bytes back to the message the protobuf runtime would build;
``tests/test_schemas.py`` checks that on random values.
"""

from __future__ import annotations

import numpy as np

from . import common_pb2, signals_pb2

_WIRE_VARINT = 0
_WIRE_FIXED64 = 1
_WIRE_LEN = 2


def _key(number: int, wire_type: int) -> bytes:
    return varint((number << 3) | wire_type)


def varint(value: int) -> bytes:
    """Unsigned LEB128 varint of a non-negative int."""
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _length_delimited(number: int, payload: bytes) -> bytes:
    return _key(number, _WIRE_LEN) + varint(len(payload)) + payload


class _DoubleRun:
    """A run of consecutive double fields written from one float64 vector."""

    def __init__(self, numbers: list[int]) -> None:
        keys = [_key(n, _WIRE_FIXED64) for n in numbers]
        # group by key width so each group is one packed numpy record array
        self._groups: list[tuple[slice, np.ndarray]] = []
        start = 0
        while start < len(keys):
            width = len(keys[start])
            stop = start
            while stop < len(keys) and len(keys[stop]) == width:
                stop += 1
            dtype = np.dtype([("k", "u1", (width,)), ("v", "<f8")])
            rec = np.zeros(stop - start, dtype=dtype)
            rec["k"] = np.array([list(k) for k in keys[start:stop]], dtype=np.uint8)
            self._groups.append((slice(start, stop), rec))
            start = stop

    def encode(self, values: np.ndarray) -> bytes:
        parts = []
        for sl, rec in self._groups:
            rec["v"] = values[sl]
            parts.append(rec.tobytes())
        return b"".join(parts)


_SIGNAL_SET = _DoubleRun([f.number for f in signals_pb2.SignalSet.DESCRIPTOR.fields])
_JOINT_VALUES = _DoubleRun([f.number for f in common_pb2.JointValues.DESCRIPTOR.fields])
_F = signals_pb2.Signals.DESCRIPTOR.fields_by_name
assert [f.number for f in signals_pb2.SignalSet.DESCRIPTOR.fields] == list(range(1, 33))


def encode_signals(
    step: int, raw: np.ndarray, norm: np.ndarray, activity: np.ndarray, valid: bool, status: int
) -> bytes:
    """Serialized ``dynswitch.v1.Signals``; arrays are float64 (32,), (32,), (4,)."""
    return b"".join(
        (
            _key(_F["step"].number, _WIRE_VARINT) + varint(step),
            _length_delimited(_F["raw"].number, _SIGNAL_SET.encode(raw)),
            _length_delimited(_F["normalised"].number, _SIGNAL_SET.encode(norm)),
            _length_delimited(_F["activity"].number, _JOINT_VALUES.encode(activity)),
            _key(_F["valid"].number, _WIRE_VARINT) + (b"\x01" if valid else b"\x00"),
            _key(_F["status"].number, _WIRE_VARINT) + varint(status),
        )
    )
