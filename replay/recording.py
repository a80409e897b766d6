"""Opening a recording: validate what it is, then decode it into per-step arrays."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..schemas import catalogue, topics
from ..schemas.errors import ReadError
from .scan import ScanResult, scan

log = logging.getLogger(__name__)

REQUIRED_TOPICS = (topics.SIGNALS, topics.CONTROL)
"""Without these a recording cannot be replayed; the others are decoded when present."""

_JOINT_FROM_ENUM = np.array([-1, 0, 1, 2, 3])


def joint_index(value: int) -> int:
    """A ``dynswitch.v1.Joint`` enum value -> joint index (0-3), -1 for none or unknown
    (protobuf keeps enum values it does not know: a value outside 0-4 is no joint)."""
    return int(_JOINT_FROM_ENUM[value]) if 0 <= value <= 4 else -1


def known_joint(value: int) -> bool:
    """True when ``value`` is a ``dynswitch.v1.Joint`` this version knows (0-4)."""
    return 0 <= value <= 4


def event_kind(value: int) -> str:
    """A ``TaskEventKind`` enum value -> its short name (``"trial_start"``), or
    ``"unknown_<value>"`` for a value this version does not know."""
    from ..schemas import events_pb2

    try:
        name = events_pb2.TaskEventKind.Name(value)
    except ValueError:
        return f"unknown_{value}"
    return name.removeprefix("TASK_EVENT_KIND_").lower()


def _unknown_enums(topic: str, field_name: str, n: int, values: set[int]) -> str:
    shown = ", ".join(str(v) for v in sorted(values)[:5])
    return (
        f"{n} {topic} messages hold a {field_name} this dynswitch does not know ({shown}); "
        "they are read as none"
    )


def joint_order(values: Any) -> list[int]:
    """A repeated ``Joint`` field -> four joint indices, padded with -1."""
    o = [joint_index(j) for j in values][:4]
    return o + [-1] * (4 - len(o))


def servo_row(state: Any) -> tuple[int, ...]:
    """The 8 registers of a ``ServoState`` kept per step: position, speed, load, voltage,
    temperature, moving, error bits, ok (the layout of ``Trial.servo_registers``)."""
    return (
        state.present_position,
        state.present_speed,
        state.present_load,
        state.present_voltage,
        state.present_temperature,
        int(state.moving),
        state.error_bits,
        int(state.ok),
    )


def servo_rows(servos: Any) -> list[tuple[int, ...]]:
    """:func:`servo_row` of the first four servos of a ``Servos`` message, zero-padded."""
    rows = [servo_row(x) for x in servos[:4]]
    return rows + [(0,) * 8] * (4 - len(rows))


@dataclass
class Trial:
    """One recording decoded into arrays of T steps (one row per /rig/signals message)."""

    path: Path
    metadata: dict[str, dict[str, str]]
    log_time_ns: np.ndarray  # (T,) int64
    step: np.ndarray  # (T,) int64
    raw: np.ndarray  # (T, 32) in catalogue units
    signals: np.ndarray  # (T, 32) normalised to [0, 1]
    activity: np.ndarray  # (T, 4) joint activity r_j
    valid: np.ndarray  # (T,) bool
    selected: np.ndarray  # (T,) int joint index in force at each step
    order_in_force: np.ndarray  # (T, 4) the switching list in force, from the selected joint
    presses: np.ndarray  # (T,) switch presses detected
    velocity: np.ndarray  # (T, 4) commanded rad/s
    lateness_ns: np.ndarray  # (T,)
    overruns: np.ndarray  # (T,)
    emg: np.ndarray | None = None  # (channels, N) float32 volts
    emg_first_index: np.ndarray | None = None  # (blocks,) first sample index per block
    emg_gaps: np.ndarray | None = None  # (blocks,) samples lost before each block
    emg_block_time_ns: np.ndarray | None = None  # (blocks,) log time of each block
    emg_rate_hz: float = topics.EMG_RATE_HZ
    emg_channels: tuple[str, ...] = ()
    servo_registers: np.ndarray | None = None  # (T, 4, 8) pos, speed, load, volt, temp, ...
    events: list[tuple[int, int, str, int, str]] = field(default_factory=list)
    predictions: np.ndarray | None = None  # (T, 4) if a learner ran
    warnings: list[str] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return int(self.log_time_ns.shape[0])

    @property
    def duration_s(self) -> float:
        return self.steps * topics.STEP_NS / 1e9

    @property
    def config(self) -> dict[str, Any]:
        text = self.metadata.get("config", {}).get("json")
        return json.loads(text) if text else {}

    @property
    def name(self) -> str:
        return self.path.name


def expected_schema(topic: str) -> str:
    return topics.MESSAGE_TYPES[topic].DESCRIPTOR.full_name


def validate(res: ScanResult, required: tuple[str, ...] = REQUIRED_TOPICS) -> dict[str, int]:
    """Check the schemas and topics of a scanned file; returns topic -> channel id."""
    p = res.path
    by_topic: dict[str, int] = {}
    ours = False
    for cid, ch in sorted(res.channels.items()):
        schema = res.schemas.get(ch.schema_id)
        name = schema.name if schema is not None else ""
        if name.startswith("dynswitch.") or ch.topic in topics.MESSAGE_TYPES:
            ours = True
        if ch.topic not in topics.MESSAGE_TYPES:
            continue
        want = expected_schema(ch.topic)
        if name != want:
            if name.startswith("dynswitch.") and not name.startswith(topics.SCHEMA_PACKAGE + "."):
                raise ReadError(
                    f"{p}: schema version {name.split('.')[1]!r} of {ch.topic} is not one this "
                    f"dynswitch knows ({topics.SCHEMA_PACKAGE})"
                )
            raise ReadError(f"{p}: topic {ch.topic} has schema {name!r}, expected {want!r}")
        if ch.message_encoding != "protobuf":
            raise ReadError(f"{p}: topic {ch.topic} is not protobuf-encoded")
        by_topic[ch.topic] = cid
    version = res.metadata.get("dynswitch", {}).get("schema_version")
    if version is not None and version != str(topics.SCHEMA_VERSION):
        raise ReadError(
            f"{p}: recording schema version {version} is not one this dynswitch knows "
            f"({topics.SCHEMA_VERSION})"
        )
    if not ours:
        if not res.channels and res.truncated_at is not None:
            raise ReadError(f"{p}: damaged beyond use ({res.problems[0]})")
        found = ", ".join(sorted({c.topic for c in res.channels.values()})) or "none"
        raise ReadError(f"{p}: not a dynswitch recording (topics: {found})")
    missing = [t for t in required if t not in by_topic]
    if missing:
        raise ReadError(f"{p}: missing topic {', '.join(missing)}")
    return by_topic


def parse_messages(path: Path, topic: str, msgs: list[Any]) -> list[Any]:
    """Protobuf messages of ``topic`` from raw messages; one that does not decode is a
    ReadError naming its log time."""
    cls = topics.MESSAGE_TYPES[topic]
    out = []
    for m in msgs:
        obj = cls()
        try:
            obj.ParseFromString(m.data)
        except Exception:  # noqa: BLE001 - protobuf raises DecodeError and others
            raise ReadError(
                f"{path}: a {topic} message at {m.log_time} ns does not decode"
            ) from None
        out.append(obj)
    return out


def load(path: str | Path, required: tuple[str, ...] = REQUIRED_TOPICS) -> Trial:
    """Scan, validate and decode one recording. Damage is reported in ``Trial.warnings``."""
    res = scan(path)
    by_topic = validate(res, required)
    per_topic: dict[int, list] = {cid: [] for cid in by_topic.values()}
    for m in res.messages:
        lst = per_topic.get(m.channel_id)
        if lst is not None:
            lst.append(m)
    warnings = list(res.problems)
    for cid, lst in per_topic.items():
        times = [m.log_time for m in lst]
        if any(b < a for a, b in zip(times, times[1:], strict=False)):
            warnings.append(
                f"{res.channels[cid].topic}: messages out of log-time order were put in order"
            )
        lst.sort(key=lambda m: (m.log_time, m.sequence))  # stable: file order on ties
    if res.damaged:
        warnings.append("the recording is damaged; `dynswitch recover` rebuilds a clean copy")

    def decoded(topic: str) -> tuple[np.ndarray, list[Any]]:
        cid = by_topic.get(topic)
        if cid is None:
            return np.zeros(0, dtype=np.int64), []
        msgs = per_topic[cid]
        out = parse_messages(res.path, topic, msgs)
        return np.array([m.log_time for m in msgs], dtype=np.int64), out

    t_sig, sig = decoded(topics.SIGNALS)
    if len(sig) == 0:
        raise ReadError(f"{res.path}: no {topics.SIGNALS} messages")
    t_unique, first = np.unique(t_sig, return_index=True)
    if len(t_unique) != len(t_sig):
        warnings.append(f"{len(t_sig) - len(t_unique)} duplicated {topics.SIGNALS} log times")
        sig = [sig[i] for i in first]
        t_sig = t_unique
    names = catalogue.SIGNAL_NAMES
    raw = np.array([[getattr(m.raw, n) for n in names] for m in sig], dtype=np.float64)
    norm = np.array([[getattr(m.normalised, n) for n in names] for m in sig], dtype=np.float64)
    act = np.array(
        [[m.activity.shoulder, m.activity.elbow, m.activity.wrist, m.activity.hand] for m in sig]
    )
    if not np.all(np.isfinite(norm)) or not np.all(np.isfinite(act)):
        bad = int(np.sum(~np.isfinite(norm).all(axis=1) | ~np.isfinite(act).all(axis=1)))
        warnings.append(f"{bad} steps hold NaN or infinite signals; they are treated as invalid")
    valid = np.array([m.valid for m in sig], dtype=bool) & np.isfinite(norm).all(axis=1)
    valid &= np.isfinite(act).all(axis=1)
    norm = np.nan_to_num(norm, nan=0.0, posinf=1.0, neginf=0.0)
    act = np.nan_to_num(act, nan=0.0, posinf=1.0, neginf=0.0)
    if np.any((norm < 0) | (norm > 1)):
        warnings.append("normalised signals outside [0, 1] were clipped")
        norm = np.clip(norm, 0.0, 1.0)
    steps = np.array([m.step for m in sig], dtype=np.int64)
    T = len(sig)

    t_ctl, ctl = decoded(topics.CONTROL)
    idx = _align(t_sig, t_ctl)
    selected = np.full(T, -1, dtype=np.int64)
    order = np.full((T, 4), -1, dtype=np.int64)
    presses = np.zeros(T, dtype=np.int64)
    vel = np.zeros((T, 4))
    late = np.zeros(T, dtype=np.int64)
    over = np.zeros(T, dtype=np.int64)
    bad_joint: set[int] = set()
    n_bad_joint = 0
    for i, k in enumerate(idx):
        if k < 0:
            continue
        c = ctl[k]
        if not known_joint(c.selected_joint) or not all(map(known_joint, c.switching_order)):
            named = (c.selected_joint, *c.switching_order)
            bad_joint.update(j for j in named if not known_joint(j))
            n_bad_joint += 1
        selected[i] = joint_index(c.selected_joint)
        order[i] = joint_order(c.switching_order)
        presses[i] = c.switch_presses
        v = c.commanded_velocity_rad_s
        vel[i] = (v.shoulder, v.elbow, v.wrist, v.hand)
        late[i] = c.timing.lateness_ns
        over[i] = c.timing.overruns
    if np.any(idx < 0):
        warnings.append(f"{int(np.sum(idx < 0))} steps have no {topics.CONTROL} message")
    if n_bad_joint:
        warnings.append(_unknown_enums(topics.CONTROL, "joint", n_bad_joint, bad_joint))
    if np.any(selected < 0):
        # a step without a known selected joint keeps the one in force before it
        _fill_forward(selected)

    trial = Trial(
        path=res.path,
        metadata=res.metadata,
        log_time_ns=t_sig,
        step=steps,
        raw=raw,
        signals=norm,
        activity=act,
        valid=valid,
        selected=selected,
        order_in_force=order,
        presses=presses,
        velocity=vel,
        lateness_ns=late,
        overruns=over,
        warnings=warnings,
    )

    t_emg, emg = decoded(topics.EMG)
    if emg:
        trial.emg_channels = tuple(emg[0].channel_names)
        trial.emg_rate_hz = emg[0].sample_rate_hz
        n_ch = len(trial.emg_channels)
        blocks = []
        for b in emg:
            a = np.asarray(b.samples, dtype=np.float32)
            if n_ch == 0 or a.size != n_ch * b.samples_per_channel:
                raise ReadError(f"{res.path}: an EMG block's size does not match its header")
            blocks.append(a.reshape(n_ch, b.samples_per_channel))
        trial.emg = np.concatenate(blocks, axis=1)
        trial.emg_first_index = np.array([b.first_sample_index for b in emg], dtype=np.int64)
        trial.emg_gaps = np.array([b.gap_samples for b in emg], dtype=np.int64)
        trial.emg_block_time_ns = t_emg

    t_srv, srv = decoded(topics.SERVOS)
    if srv:
        regs = np.zeros((T, 4, 8), dtype=np.int64)
        for i, k in enumerate(_align(t_sig, t_srv)):
            if k < 0:
                continue
            regs[i] = servo_rows(srv[k].servos)
        trial.servo_registers = regs
        limits = np.array([1023, 2047, 2047, 255, 255, 1, 255, 1])
        bad = (regs < 0) | (regs > limits)
        if bad.any():
            warnings.append(
                f"{int(bad.any(axis=(1, 2)).sum())} steps hold servo register values outside "
                "their AX-12 ranges"
            )

    t_ev, evs = decoded(topics.EVENTS)
    bad_kinds = {e.kind for e in evs if event_kind(e.kind).startswith("unknown_")}
    for t, e in zip(t_ev, evs, strict=True):
        trial.events.append((int(t), int(e.step), event_kind(e.kind), int(e.ball), e.text))
    if bad_kinds:
        n = sum(1 for e in evs if e.kind in bad_kinds)
        shown = ", ".join(str(v) for v in sorted(bad_kinds)[:5])
        warnings.append(
            f"{n} {topics.EVENTS} messages hold an event kind this dynswitch does not know "
            f"({shown}); they are kept as unknown_<value>"
        )

    t_pr, prs = decoded(topics.PREDICTIONS)
    if prs:
        p = np.full((T, 4), np.nan)
        for i, k in enumerate(_align(t_sig, t_pr)):
            if k >= 0:
                v = prs[k].prediction
                p[i] = (v.shoulder, v.elbow, v.wrist, v.hand)
        trial.predictions = p
    for w in warnings:
        log.warning("%s: %s", res.path.name, w)
    return trial


def _align(t_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For each reference time the index of the message with the same log time, or -1."""
    if len(t) == 0:
        return np.full(len(t_ref), -1, dtype=np.int64)
    k = np.searchsorted(t, t_ref)
    k = np.clip(k, 0, len(t) - 1)
    return np.where(t[k] == t_ref, k, -1)


def _fill_forward(a: np.ndarray) -> None:
    last = 0
    for i in range(len(a)):
        if a[i] < 0:
            a[i] = last
        else:
            last = a[i]


@dataclass
class PredictionTrack:
    """A /learn/predictions topic decoded into arrays of T steps."""

    path: Path
    metadata: dict[str, dict[str, str]]
    log_time_ns: np.ndarray  # (T,) int64, the source steps' log times
    step: np.ndarray  # (T,)
    prediction: np.ndarray  # (T, 4) p_j
    normalised: np.ndarray  # (T, 4) p_j (1 - gamma)
    order: np.ndarray  # (T, 4) dynamic switching order, first offered in column 0
    selected: np.ndarray  # (T,)
    pass_number: np.ndarray  # (T,)
    warnings: list[str] = field(default_factory=list)


def load_predictions(path: str | Path) -> PredictionTrack:
    """Decode the /learn/predictions topic of a file (from `dynswitch replay` or the rig)."""
    res = scan(path)
    by_topic = validate(res, required=(topics.PREDICTIONS,))
    cid = by_topic[topics.PREDICTIONS]
    msgs = sorted((m for m in res.messages if m.channel_id == cid), key=lambda m: m.log_time)
    rows = parse_messages(res.path, topics.PREDICTIONS, msgs)
    n = len(rows)

    def jv(v: Any) -> tuple[float, float, float, float]:
        return (v.shoulder, v.elbow, v.wrist, v.hand)

    order = np.array([joint_order(r.switching_order) for r in rows], dtype=np.int64).reshape(n, 4)
    warnings = list(res.problems)
    if res.damaged:
        warnings.append("the file is damaged; `dynswitch recover` rebuilds a clean copy")
    bad = [r for r in rows if not all(map(known_joint, (r.selected_joint, *r.switching_order)))]
    if bad:
        values = {j for r in bad for j in (r.selected_joint, *r.switching_order)}
        unknown = {j for j in values if not known_joint(j)}
        warnings.append(_unknown_enums(topics.PREDICTIONS, "joint", len(bad), unknown))
    for w in warnings:
        log.warning("%s: %s", res.path.name, w)
    return PredictionTrack(
        path=res.path,
        metadata=res.metadata,
        log_time_ns=np.array([m.log_time for m in msgs], dtype=np.int64),
        step=np.array([r.step for r in rows], dtype=np.int64),
        prediction=np.array([jv(r.prediction) for r in rows]).reshape(n, 4),
        normalised=np.array([jv(r.normalised) for r in rows]).reshape(n, 4),
        order=order,
        selected=np.array([joint_index(r.selected_joint) for r in rows], dtype=np.int64),
        pass_number=np.array([getattr(r, "pass") for r in rows], dtype=np.int64),
        warnings=warnings,
    )
