"""Topic names, message types and the schema version: the contract of a recording."""

from __future__ import annotations

from . import control_pb2, emg_pb2, events_pb2, predictions_pb2, servos_pb2, signals_pb2

SCHEMA_PACKAGE = "dynswitch.v1"
SCHEMA_VERSION = 1
PROFILE = "dynswitch"

SIGNALS = "/rig/signals"
SERVOS = "/rig/servos"
EMG = "/rig/emg"
CONTROL = "/rig/control"
EVENTS = "/task/events"
PREDICTIONS = "/learn/predictions"

MESSAGE_TYPES = {
    SIGNALS: signals_pb2.Signals,
    SERVOS: servos_pb2.Servos,
    EMG: emg_pb2.EmgBlock,
    CONTROL: control_pb2.Control,
    EVENTS: events_pb2.TaskEvent,
    PREDICTIONS: predictions_pb2.Predictions,
}
"""Topic -> protobuf message class."""

RIG_TOPICS = (SIGNALS, SERVOS, EMG, CONTROL, EVENTS)
"""Topics every rig recording holds."""

STEP_HZ = 50.0
STEP_NS = 20_000_000
EMG_RATE_HZ = 2000.0
EMG_BLOCK = 40  # samples per channel per step
