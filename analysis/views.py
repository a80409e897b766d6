"""Rerun views of a trial: predictions against activity, and the whole rig stream.

One layout for every way a trial reaches rerun: a recording (and its predictions) written to
an ``.rrd`` file or sent to a viewer (`dynswitch view`), the held-out trial of an evaluation,
and a trial streamed live while it is recorded or replayed (:class:`LiveView`). All of them go
through :class:`StepBatch` and the same sender, so a live viewer and a file hold the same
entities:

=============================  =========  ===================================================
entity                         rate       what
=============================  =========  ===================================================
``joints/<j>/activity``        50 Hz      joint activity r_j in {0, 1} (step line)
``joints/<j>/prediction``      50 Hz      time-normalised prediction p_j (1 - gamma)
``joints/<j>/decision``        per case   the decision point of a switching case, on the
                                          joint ranked first there, at its prediction
``control/selected``           changes    selected joint (state)
``control/order``              changes    switching order in force, from the selected joint
``learn/order``                changes    the learner's order, joint offered first leftmost
``emg/<channel>/raw``          2 kHz      raw EMG, volts, one row per sample
``emg/<channel>/mav``          50 Hz      mean absolute value of the channel, volts
``servos/<quantity>/<j>``      50 Hz      position, velocity, load (AX-12 units, signed,
                                          + = counter-clockwise), temperature (deg C),
                                          voltage (V)
``force/hand``                 50 Hz      gripper force sensor, volts
``events/task``                as logged  task events (trial start/end, balls, fumbles)
``events/switches``            presses    switch presses and the joint they selected
``events/decisions``           per case   each switching case: the order offered, the rank
``events/emg``                 gaps       EMG samples lost before a block
=============================  =========  ===================================================

Timelines: ``time`` (duration since the trial's first step) and ``step`` (the 50 Hz step
index). Bulk data goes through ``send_columns``; ``rerun`` is imported only when a view is
built, so importing dynswitch stays light.
"""

from __future__ import annotations

import logging
import os
import queue
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..capture.ax12 import DIRECTION_BIT
from ..replay.recording import PredictionTrack, Trial, load, load_predictions
from ..schemas import catalogue, topics
from ..schemas.catalogue import JOINTS
from ..schemas.errors import DynswitchError, ReadError, RecordingError
from . import switching as sw

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

log = logging.getLogger(__name__)

APPLICATION_ID = "dynswitch"
TIME = "time"
STEP = "step"
FIG5_JOINTS = ("elbow", "shoulder", "wrist", "hand")
"""Joint views from top to bottom, as in the paper's Fig. 5."""

SERVO_QUANTITIES: dict[str, str] = {
    "position": "servo position (AX-12 units, 0.29 deg)",
    "velocity": "servo velocity (AX-12 units, 0.111 rpm, + = CCW)",
    "load": "servo load (AX-12 units, 0.1 % of max torque, + = CCW)",
    "temperature": "servo temperature (deg C)",
    "voltage": "servo voltage (V)",
}
"""Servo quantity -> view title with its unit."""

# matplotlib's tab colours, as in the report's figures; the hand is light grey, not black,
# because rerun draws on a dark background
COLOURS: dict[str, tuple[int, int, int]] = {
    "shoulder": (44, 160, 44),
    "elbow": (31, 119, 180),
    "wrist": (214, 39, 40),
    "hand": (200, 200, 200),
}
_EMG_COLOURS = ((255, 170, 60), (120, 200, 255), (220, 120, 255))
_MAV_SIGNAL_FOR_CHANNEL = ("emg1_mav", "emg2_mav", "emg_switch_mav")
_FORCE = catalogue.signal_index("hand_force")


def activity_path(joint: str) -> str:
    return f"joints/{joint}/activity"


def prediction_path(joint: str) -> str:
    return f"joints/{joint}/prediction"


def decision_path(joint: str) -> str:
    return f"joints/{joint}/decision"


def emg_raw_path(channel: str) -> str:
    return f"emg/{channel}/raw"


def emg_mav_path(channel: str) -> str:
    return f"emg/{channel}/mav"


def servo_path(quantity: str, joint: str) -> str:
    return f"servos/{quantity}/{joint}"


SELECTED = "control/selected"
ORDER_IN_FORCE = "control/order"
LEARNED_ORDER = "learn/order"
FORCE = "force/hand"
TASK_LOG = "events/task"
SWITCH_LOG = "events/switches"
DECISION_LOG = "events/decisions"
EMG_LOG = "events/emg"


def entity_paths(channels: tuple[str, ...], predictions: bool = True) -> list[str]:
    """Every entity a view of a trial with these EMG ``channels`` can hold, sorted."""
    out = [activity_path(j) for j in JOINTS]
    out += [SELECTED, ORDER_IN_FORCE, FORCE, TASK_LOG, SWITCH_LOG, DECISION_LOG, EMG_LOG]
    if predictions:
        out += [prediction_path(j) for j in JOINTS] + [decision_path(j) for j in JOINTS]
        out.append(LEARNED_ORDER)
    out += [p for c in channels for p in (emg_raw_path(c), emg_mav_path(c))]
    out += [servo_path(q, j) for q in SERVO_QUANTITIES for j in JOINTS]
    return sorted(out)


def mav_signal(channel: str, position: int) -> str:
    """The catalogue's MAV signal of EMG ``channel`` (``emg1_extensor`` -> ``emg1_mav``);
    channels with other names go by their position in the block."""
    for name in _MAV_SIGNAL_FOR_CHANNEL:
        base = name.removesuffix("_mav")
        if channel == base or channel.startswith(base + "_"):
            return name
    return _MAV_SIGNAL_FOR_CHANNEL[min(position, len(_MAV_SIGNAL_FOR_CHANNEL) - 1)]


def _joint_name(j: int) -> str:
    return JOINTS[j] if 0 <= j < len(JOINTS) else "none"


def _order_text(order: np.ndarray) -> str:
    return " > ".join(_joint_name(int(j)) for j in order if j >= 0)


# --------------------------------------------------------------------------------------------
# What a view is made of


@dataclass(frozen=True)
class Decision:
    """A switching case as the view marks it (Sec. IV-C): ``current`` stopped at ``step``."""

    time_ns: int  # since trial start
    step: int
    current: int  # joint whose movement ended
    next: int  # joint moved next
    offered: tuple[int, ...] | None  # the learner's order at the decision, first offered first
    value: float | None  # normalised prediction of the joint offered first, there


@dataclass
class StepBatch:
    """A run of n consecutive 50 Hz steps of one trial, with its EMG samples and events.

    Times are nanoseconds since the trial's first step. ``normalised`` and ``offered`` are
    None when no learner's predictions go with the trial.
    """

    time_ns: np.ndarray  # (n,) int64
    step: np.ndarray  # (n,) int64
    activity: np.ndarray  # (n, 4) r_j
    selected: np.ndarray  # (n,) joint index, -1 for none
    order_in_force: np.ndarray  # (n, 4) joint indices, the selected joint first
    presses: np.ndarray  # (n,) switch presses detected in the step
    raw: np.ndarray  # (n, 32) catalogue units
    servo: np.ndarray | None = None  # (n, 4, 8) AX-12 registers as in Trial.servo_registers
    normalised: np.ndarray | None = None  # (n, 4) p_j (1 - gamma)
    offered: np.ndarray | None = None  # (n, 4) the learner's order, offered first in column 0
    emg: np.ndarray | None = None  # (channels, m) volts
    emg_time_ns: np.ndarray | None = None  # (m,) int64
    emg_step: np.ndarray | None = None  # (m,) int64
    emg_gaps: list[tuple[int, int, int]] = field(default_factory=list)  # (time_ns, step, lost)
    events: list[tuple[int, int, str, int, str]] = field(default_factory=list)  # (t, step, ...)
    decisions: list[Decision] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return int(self.time_ns.shape[0])


def emg_block_sizes(trial: Trial) -> np.ndarray:
    """Samples per channel in each EMG block of ``trial``, (blocks,) int64.

    Blocks carry the index of their first sample and the samples lost before them, so block
    b holds ``first[b + 1] - gap[b + 1] - first[b]`` samples; the last holds the rest.
    """
    if trial.emg is None or trial.emg_first_index is None or trial.emg_gaps is None:
        return np.zeros(0, dtype=np.int64)
    first, gaps, n = trial.emg_first_index, trial.emg_gaps, int(trial.emg.shape[1])
    sizes = np.empty(len(first), dtype=np.int64)
    sizes[:-1] = first[1:] - gaps[1:] - first[:-1]
    sizes[-1] = n - int(sizes[:-1].sum())
    if len(first) and (sizes.min() < 0):
        if n % len(first):
            raise ReadError(f"{trial.path}: EMG block indices do not add up to the samples")
        sizes[:] = n // len(first)
    return sizes


def _emg_sample_times(
    block_time_ns: np.ndarray, block_step: np.ndarray, sizes: np.ndarray, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample times: sample k of a block sits k / rate after the block's log time."""
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    within = np.arange(int(sizes.sum()), dtype=np.int64) - np.repeat(starts, sizes)
    t = np.repeat(block_time_ns, sizes) + np.round(within * (1e9 / rate_hz)).astype(np.int64)
    return t, np.repeat(block_step, sizes)


def batch_from_trial(
    trial: Trial,
    normalised: np.ndarray | None = None,
    offered: np.ndarray | None = None,
    rows: np.ndarray | slice | None = None,
    events_after_ns: int | None = None,
    decisions: bool = True,
    merge_steps: int = sw.DEFAULT_MERGE_STEPS,
) -> StepBatch:
    """The steps ``rows`` of a decoded trial (all by default) as a batch.

    ``normalised`` and ``offered`` are (T, 4) over the whole trial. Events with a log time in
    ``(events_after_ns, last row]`` are included (all up to the last row when None); the
    decision points are those of the whole trial when ``decisions`` (movements separated by
    fewer than ``merge_steps`` idle steps are one movement).
    """
    rows = slice(None) if rows is None else rows
    t0 = int(trial.log_time_ns[0])
    times = trial.log_time_ns[rows]
    b = StepBatch(
        time_ns=times - t0,
        step=trial.step[rows],
        activity=trial.activity[rows],
        selected=trial.selected[rows],
        order_in_force=trial.order_in_force[rows],
        presses=trial.presses[rows],
        raw=trial.raw[rows],
        servo=None if trial.servo_registers is None else trial.servo_registers[rows],
        normalised=None if normalised is None else normalised[rows],
        offered=None if offered is None else offered[rows],
    )
    if len(times) == 0:
        return b
    last = int(times[-1])
    if trial.emg is not None and trial.emg_block_time_ns is not None:
        sizes = emg_block_sizes(trial)
        bt = trial.emg_block_time_ns
        k = np.searchsorted(trial.log_time_ns, bt).clip(0, trial.steps - 1)
        block_step = np.where(
            trial.log_time_ns[k] == bt, trial.step[k], (bt - t0) // topics.STEP_NS
        )
        keep = np.isin(bt, times)
        sample_keep = np.repeat(keep, sizes)
        tt, ss = _emg_sample_times(bt[keep] - t0, block_step[keep], sizes[keep], trial.emg_rate_hz)
        b.emg = trial.emg if keep.all() else trial.emg[:, sample_keep]
        b.emg_time_ns, b.emg_step = tt, ss
        assert trial.emg_gaps is not None
        for i in np.flatnonzero(keep & (trial.emg_gaps > 0)):
            b.emg_gaps.append((int(bt[i] - t0), int(block_step[i]), int(trial.emg_gaps[i])))
    lo = -(1 << 62) if events_after_ns is None else events_after_ns
    b.events = [
        (t - t0, s, k, ball, text) for t, s, k, ball, text in trial.events if lo < t <= last
    ]
    if decisions:
        moves = sw.movements(trial.activity, merge_steps)
        for c in sw.switching_cases(moves):
            b.decisions.append(_decision(trial, c.decision, c.current, c.next, normalised, offered))
    return b


def _decision(
    trial: Trial,
    row: int,
    current: int,
    nxt: int,
    normalised: np.ndarray | None,
    offered: np.ndarray | None,
) -> Decision:
    t = int(trial.log_time_ns[row] - trial.log_time_ns[0])
    if normalised is None or offered is None:
        return Decision(t, int(trial.step[row]), current, nxt, None, None)
    o = tuple(int(j) for j in offered[row])
    if o[0] < 0:  # no prediction for this step
        return Decision(t, int(trial.step[row]), current, nxt, None, None)
    return Decision(t, int(trial.step[row]), current, nxt, o, float(normalised[row, o[0]]))


class DecisionTracker:
    """Switching cases found online, one step at a time, exactly as
    ``switching_cases(movements(activity))`` finds them over a whole trial.

    A movement is finished once ``merge_steps`` steps without activity have followed it; a
    case is reported when the movement after it has started and it is finished.
    """

    def __init__(self, merge_steps: int = sw.DEFAULT_MERGE_STEPS) -> None:
        self.merge_steps = merge_steps
        self._moves: list[list[Any]] = []  # [joint, end step index, finished, info at end]
        self._open: dict[int, int] = {}  # joint -> index of its unfinished movement
        self._next_case = 0
        self._i = 0

    def update(self, activity: np.ndarray, info: Any = None) -> list[tuple[Any, int, int]]:
        """One step's activity (4,); returns the cases now known: (info at the decision,
        current joint, next joint). ``info`` is kept for the step a movement ends at."""
        i = self._i
        for j in range(len(activity)):
            if activity[j] > 0.5:
                m = self._open.get(j)
                if m is not None and i - self._moves[m][1] - 1 < self.merge_steps:
                    self._moves[m][1] = i
                    self._moves[m][3] = info
                else:
                    if m is not None:
                        self._moves[m][2] = True
                    self._open[j] = len(self._moves)
                    self._moves.append([j, i, False, info])
        for j, m in list(self._open.items()):
            if i - self._moves[m][1] >= self.merge_steps:
                self._moves[m][2] = True
                del self._open[j]
        self._i += 1
        return self._cases()

    def finish(self) -> list[tuple[Any, int, int]]:
        """The cases left when the trial ends."""
        for m in self._open.values():
            self._moves[m][2] = True
        self._open.clear()
        return self._cases()

    def _cases(self) -> list[tuple[Any, int, int]]:
        out = []
        while self._next_case + 1 < len(self._moves) and self._moves[self._next_case][2]:
            a, b = self._moves[self._next_case], self._moves[self._next_case + 1]
            if a[0] != b[0]:
                out.append((a[3], a[0], b[0]))
            self._next_case += 1
        return out


# --------------------------------------------------------------------------------------------
# The layout


def blueprint(channels: tuple[str, ...]) -> rrb.Blueprint:
    """The default layout: tab "switching" (the four joint views of Fig. 5, the selected
    joint and switching orders as states, the event log), tab "EMG" (raw and MAV per channel)
    and tab "servos and force" (one view per servo quantity, all joints, and the grip force).
    """
    import rerun.blueprint as rrb

    joint_views = [
        rrb.TimeSeriesView(
            origin=f"joints/{j}",
            name=f"{j}: prediction p(1-gamma) over activity",
            axis_y=rrb.ScalarAxis(range=(-0.05, 1.1)),
            plot_legend=rrb.PlotLegend(visible=False),
        )
        for j in FIG5_JOINTS
    ]
    states = rrb.StateTimelineView(
        origin="/",
        contents=[SELECTED, ORDER_IN_FORCE, LEARNED_ORDER],
        name="selected joint and switching orders",
    )
    events = rrb.TextLogView(origin="events", name="events")
    switching = rrb.Horizontal(
        rrb.Vertical(*joint_views, states, row_shares=[1, 1, 1, 1, 0.9]),
        events,
        column_shares=[3, 1],
        name="switching",
    )
    emg = rrb.Vertical(
        *[
            rrb.TimeSeriesView(origin=f"emg/{c}", name=f"EMG {c} (V): raw and MAV")
            for c in channels
        ],
        name="EMG",
    )
    servos = rrb.Grid(
        *[rrb.TimeSeriesView(origin=f"servos/{q}", name=t) for q, t in SERVO_QUANTITIES.items()],
        rrb.TimeSeriesView(origin="force", name="grip force (V)"),
        grid_columns=2,
        name="servos and force",
    )
    return rrb.Blueprint(
        rrb.Tabs(switching, emg, servos, active_tab=0),
        rrb.TimePanel(timeline=TIME),
        collapse_panels=False,
    )


# --------------------------------------------------------------------------------------------
# Sending


class _Sender:
    """Sends batches of one trial to a recording stream; remembers what state changes need."""

    def __init__(self, rec: rr.RecordingStream, channels: tuple[str, ...], name: str) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.channels = channels
        self._last: dict[str, np.ndarray] = {}
        self._last_selected = -1
        self.rows = 0
        self.emg_samples = 0
        self._styles: dict[str, Any] = {}  # logged (static) with an entity's first data
        rec.send_recording_name(name)
        for j in JOINTS:
            c = COLOURS[j]
            self._static(
                activity_path(j),
                rr.SeriesLines(
                    colors=[(*c, 110)],
                    widths=3.0,
                    names=f"{j} activity",
                    interpolation_mode="StepAfter",
                ),
            )
            self._static(
                prediction_path(j), rr.SeriesLines(colors=[c], widths=1.5, names=f"{j} prediction")
            )
            self._static(
                decision_path(j),
                rr.SeriesPoints(
                    colors=[c], markers="Down", marker_sizes=6.0, names=f"{j} ranked first"
                ),
            )
            for q in SERVO_QUANTITIES:
                self._static(servo_path(q, j), rr.SeriesLines(colors=[c], names=j))
        self._static(
            SELECTED,
            rr.StateConfiguration(values=list(JOINTS), colors=[COLOURS[j] for j in JOINTS]),
        )
        self._static(FORCE, rr.SeriesLines(colors=[(230, 230, 90)], names="hand force"))
        for k, ch in enumerate(channels):
            c = _EMG_COLOURS[k % len(_EMG_COLOURS)]
            self._static(
                emg_raw_path(ch), rr.SeriesLines(colors=[(*c, 150)], widths=1.0, names=f"{ch} raw")
            )
            self._static(
                emg_mav_path(ch),
                rr.SeriesLines(colors=[(255, 255, 255)], widths=2.0, names=f"{ch} MAV"),
            )

    def _static(self, path: str, archetype: Any) -> None:
        self._styles[path] = archetype

    def _columns(self, path: str, time_ns: np.ndarray, step: np.ndarray, columns: Any) -> None:
        rr = self.rr
        style = self._styles.pop(path, None)
        if style is not None:
            self.rec.log(path, style, static=True, strict=True)
        self.rec.send_columns(
            path,
            indexes=[
                rr.TimeColumn(TIME, duration=np.asarray(time_ns, dtype="timedelta64[ns]")),
                rr.TimeColumn(STEP, sequence=np.asarray(step, dtype=np.int64)),
            ],
            columns=columns,
            strict=True,
        )

    def _scalars(self, path: str, time_ns: np.ndarray, step: np.ndarray, v: np.ndarray) -> None:
        v = np.asarray(v, dtype=np.float64)
        self._columns(path, time_ns, step, self.rr.Scalars.columns(scalars=v))

    def _texts(self, path: str, entries: list[tuple[int, int, str, str]]) -> None:
        """(time_ns, step, text, level) entries."""
        if not entries:
            return
        t, s, text, level = zip(*entries, strict=True)
        cols = self.rr.TextLog.columns(text=list(text), level=list(level))
        self._columns(path, np.array(t), np.array(s), cols)

    def _states(self, path: str, time_ns: np.ndarray, step: np.ndarray, codes: np.ndarray) -> None:
        """Joint codes (n,) or orders (n, 4) as states: sends the rows where the state
        differs from the one before (in this or an earlier batch)."""
        c = np.asarray(codes, dtype=np.int64).reshape(len(time_ns), -1)
        if c.shape[0] == 0:
            return
        prev = self._last.get(path)
        changed = np.empty(c.shape[0], dtype=bool)
        changed[0] = prev is None or not np.array_equal(prev, c[0])
        changed[1:] = np.any(c[1:] != c[:-1], axis=1)
        self._last[path] = c[-1].copy()
        k = np.flatnonzero(changed)
        if len(k):
            text = [_order_text(c[i]) if c.shape[1] > 1 else _joint_name(int(c[i, 0])) for i in k]
            cols = self.rr.StateChange.columns(state=text)
            self._columns(path, time_ns[k], step[k], cols)

    def send(self, b: StepBatch) -> None:
        """Send one batch; batches of a trial go in time order."""
        if b.steps:
            self._send_steps(b)
        if b.emg is not None and b.emg_time_ns is not None and b.emg_step is not None:
            for k, ch in enumerate(self.channels[: b.emg.shape[0]]):
                self._scalars(emg_raw_path(ch), b.emg_time_ns, b.emg_step, b.emg[k])
            self.emg_samples += int(b.emg_time_ns.shape[0])
        self._texts(
            EMG_LOG,
            [(t, s, f"{n} EMG samples lost before this block", "WARN") for t, s, n in b.emg_gaps],
        )
        self._texts(TASK_LOG, [_event_entry(e) for e in b.events])
        self._send_decisions(b.decisions)

    def _send_steps(self, b: StepBatch) -> None:
        t, s = b.time_ns, b.step
        for j, name in enumerate(JOINTS):
            self._scalars(activity_path(name), t, s, b.activity[:, j])
            if b.normalised is not None:
                self._scalars(prediction_path(name), t, s, b.normalised[:, j])
        self._scalars(FORCE, t, s, b.raw[:, _FORCE])
        for k, ch in enumerate(self.channels):
            mav = catalogue.signal_index(mav_signal(ch, k))
            self._scalars(emg_mav_path(ch), t, s, b.raw[:, mav])
        if b.servo is not None:
            for q, v in servo_values(b.servo).items():
                for j, name in enumerate(JOINTS):
                    self._scalars(servo_path(q, name), t, s, v[:, j])
        self._states(SELECTED, t, s, b.selected)
        self._states(ORDER_IN_FORCE, t, s, b.order_in_force)
        if b.offered is not None:
            self._states(LEARNED_ORDER, t, s, b.offered)
        switches = []
        prev = self._last_selected
        for i in np.flatnonzero(b.presses > 0):
            before = prev if i == 0 else int(b.selected[i - 1])
            n = int(b.presses[i])
            what = f"{n} switch press{'es' if n > 1 else ''}: "
            what += f"{_joint_name(before)} -> {_joint_name(int(b.selected[i]))}"
            switches.append((int(t[i]), int(s[i]), what, "INFO"))
        self._texts(SWITCH_LOG, switches)
        self._last_selected = int(b.selected[-1])
        self.rows += b.steps

    def _send_decisions(self, decisions: list[Decision]) -> None:
        if not decisions:
            return
        entries = []
        for d in decisions:
            text = f"{_joint_name(d.current)} stopped, {_joint_name(d.next)} moved next"
            if d.offered is not None:
                rank = sw.order_rank(d.offered, d.next)
                text += f": offered {_order_text(np.array(d.offered))} (rank {rank})"
            entries.append((d.time_ns, d.step, text, "INFO"))
        self._texts(DECISION_LOG, entries)
        for j, name in enumerate(JOINTS):
            mine = [d for d in decisions if d.offered is not None and d.offered[0] == j]
            if mine:
                self._scalars(
                    decision_path(name),
                    np.array([d.time_ns for d in mine]),
                    np.array([d.step for d in mine]),
                    np.array([d.value for d in mine]),
                )


def _event_entry(e: tuple[int, int, str, int, str]) -> tuple[int, int, str, str]:
    t, step, kind, ball, text = e
    what = kind.replace("_", " ")
    if ball:
        what += f" (ball {ball})"
    if text:
        what += f": {text}"
    return (t, step, what, "WARN" if kind in ("fault", "fumble") else "INFO")


def servo_values(registers: np.ndarray) -> dict[str, np.ndarray]:
    """AX-12 registers (n, 4, 8) -> quantity -> (n, 4) in the view's units: position and the
    signed velocity and load in register units (+ = counter-clockwise), temperature in
    deg C, voltage in volts."""
    r = np.asarray(registers, dtype=np.int64)

    def signed(v: np.ndarray) -> np.ndarray:
        mag = (v & 0x3FF).astype(np.float64)
        return np.where(v & DIRECTION_BIT, -mag, mag)

    return {
        "position": r[..., 0].astype(np.float64),
        "velocity": signed(r[..., 1]),
        "load": signed(r[..., 2]),
        "temperature": r[..., 4].astype(np.float64),
        "voltage": r[..., 3] / 10.0,
    }


# --------------------------------------------------------------------------------------------
# Where the data goes


@dataclass(frozen=True)
class Sink:
    """Where a view goes: ``save`` to ``path``, ``spawn`` a viewer, or ``serve`` over gRPC
    on ``host``:``port`` (loopback unless told otherwise)."""

    kind: str
    path: Path | None = None
    host: str = "127.0.0.1"
    port: int = 9876

    @property
    def url(self) -> str:
        """The address a viewer connects to (``rerun URL``)."""
        return f"rerun+http://{self.host}:{self.port}/proxy"


def parse_sink(text: str) -> Sink:
    """``spawn``, ``serve``, ``serve:PORT``, ``serve:HOST:PORT`` or ``save:PATH``."""
    kind, _, rest = text.partition(":")
    if kind == "save":
        if not rest:
            raise DynswitchError("rerun mode save needs a path: save:PATH.rrd")
        return Sink("save", path=Path(rest))
    if kind in ("spawn", "serve"):
        host, port = "127.0.0.1", 9876
        if rest:
            h, _, p = rest.rpartition(":")
            try:
                port = int(p)
            except ValueError:
                raise DynswitchError(f"rerun mode {text!r}: {p!r} is not a port") from None
            host = h or host
        if not 0 < port < 65536:
            raise DynswitchError(f"rerun mode {text!r}: port {port} is out of range")
        return Sink(kind, host=host, port=port)
    raise DynswitchError(f"rerun mode {text!r} is not spawn, serve[:HOST:PORT] or save:PATH")


def _stream(sink: Sink, bp: rrb.Blueprint, hosted: bool) -> rr.RecordingStream:
    """A new recording (one per trial) connected to ``sink``. With ``hosted`` a gRPC server
    of an earlier stream is already listening at the sink's address."""
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=True)
    if sink.kind == "save":
        assert sink.path is not None
        rec.save(sink.path, default_blueprint=bp)
    elif sink.kind == "spawn":
        rec.spawn(port=sink.port, default_blueprint=bp)
    elif hosted:
        rec.set_sinks(rr.GrpcSink(sink.url), default_blueprint=bp)
    else:
        rec.set_sinks(rr.GrpcServerSink(bind_ip=sink.host, port=sink.port), default_blueprint=bp)
    return rec


def _check_out(path: Path, force: bool) -> None:
    if path.exists() and not force:
        raise RecordingError(f"{path} exists; use --force to overwrite it")
    if path.is_dir():
        raise RecordingError(f"{path} is a directory")


# --------------------------------------------------------------------------------------------
# Views of files


@dataclass
class ViewResult:
    """What a view of a trial sent: steps, EMG samples and decision points, and where."""

    trial: str
    steps: int
    emg_samples: int
    decisions: int
    predictions: bool
    path: Path | None = None
    url: str | None = None
    _rec: Any = None

    def close(self) -> None:
        """Flush and disconnect (a served view stops serving)."""
        if self._rec is not None:
            self._rec.flush()
            self._rec.disconnect()
            self._rec = None


def align_predictions(trial: Trial, track: PredictionTrack) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a predictions track that belong to ``trial``'s steps (by log time):
    normalised (T, 4) and order (T, 4); steps without a prediction are NaN and -1.

    A predictions file from `dynswitch replay` names its sources by SHA-256; a recording that
    is not among them is refused (trials of different sessions can share log times).
    """
    sources = track.metadata.get("sources", {}).get("json")
    if sources and track.path.resolve() != trial.path.resolve():
        import hashlib
        import json

        listed = json.loads(sources)
        with open(trial.path, "rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
        if digest not in {s.get("sha256") for s in listed}:
            names = ", ".join(s.get("name", "?") for s in listed)
            raise ReadError(f"{track.path} holds predictions for {names}, not for {trial.name}")
    k = np.searchsorted(track.log_time_ns, trial.log_time_ns).clip(0, max(len(track.step) - 1, 0))
    hit = (
        track.log_time_ns[k] == trial.log_time_ns
        if len(track.step)
        else np.zeros(trial.steps, bool)
    )
    if not hit.any():
        raise ReadError(f"{track.path} holds no predictions for the steps of {trial.name}")
    if len(np.unique(track.log_time_ns)) != len(track.log_time_ns):
        raise ReadError(f"{track.path} holds two predictions for one log time; give one trial's")
    norm = np.full((trial.steps, 4), np.nan)
    order = np.full((trial.steps, 4), -1, dtype=np.int64)
    norm[hit] = track.normalised[k[hit]]
    order[hit] = track.order[k[hit]]
    return norm, order


def _normalise(
    trial: Trial, predictions: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    from ..learn import switching_orders

    P = np.asarray(predictions, dtype=np.float64)
    if P.shape != (trial.steps, 4):
        raise DynswitchError(f"predictions are {P.shape}, the trial has {trial.steps} steps")
    return P * (1.0 - gamma), switching_orders(P, trial.selected.astype(np.int64))


def send_trial(
    trial: Trial,
    sink: Sink | str,
    normalised: np.ndarray | None = None,
    offered: np.ndarray | None = None,
    force: bool = False,
    merge_steps: int = sw.DEFAULT_MERGE_STEPS,
) -> ViewResult:
    """Build the view of a decoded trial and send it to ``sink``.

    ``normalised`` (T, 4) are the time-normalised predictions p_j (1 - gamma) and
    ``offered`` (T, 4) the learner's order at each step (both or neither). A saved view is
    written to a temporary file and renamed when complete, so an existing file is either
    kept or replaced whole; spawned and served views stay connected until ``close()``.
    """
    sink = parse_sink(sink) if isinstance(sink, str) else sink
    if (normalised is None) != (offered is None):
        raise DynswitchError("predictions need both their normalised values and their orders")
    batch = batch_from_trial(trial, normalised, offered, merge_steps=merge_steps)
    bp = blueprint(trial.emg_channels)
    result = ViewResult(
        trial=trial.name,
        steps=batch.steps,
        emg_samples=0,
        decisions=len(batch.decisions),
        predictions=normalised is not None,
    )
    if sink.kind != "save":
        rec = _stream(sink, bp, hosted=False)
        sender = _Sender(rec, trial.emg_channels, trial.name)
        _send_properties(rec, trial)
        sender.send(batch)
        rec.flush()
        result.emg_samples = sender.emg_samples
        result.url = sink.url if sink.kind == "serve" else None
        result._rec = rec
        return result
    assert sink.path is not None
    out = sink.path
    _check_out(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial")
    rec = _stream(Sink("save", path=tmp), bp, hosted=False)
    try:
        sender = _Sender(rec, trial.emg_channels, trial.name)
        _send_properties(rec, trial)
        sender.send(batch)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, out)
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    result.emg_samples = sender.emg_samples
    result.path = out
    return result


def _send_properties(rec: rr.RecordingStream, trial: Trial) -> None:
    import rerun as rr

    meta = trial.metadata.get("dynswitch", {})
    keep = ("subject", "session", "trial", "rig", "seed", "switching", "switching_order")
    values = {k: str(meta[k]) for k in keep if k in meta}
    values["file"] = trial.name
    rec.send_property("dynswitch", rr.AnyValues(**values))


def view_files(
    recording: str | Path,
    predictions: str | Path | None = None,
    sink: Sink | str | None = None,
    force: bool = False,
    on_stage: Callable[[str], None] | None = None,
) -> ViewResult:
    """`dynswitch view`: a recording and, optionally, a predictions file to ``sink`` (by
    default saved beside the recording as ``.rrd``). Without a predictions file, the
    recording's own /learn/predictions (from a learner on the rig) are used when present."""
    recording = Path(recording)
    if sink is None:
        sink = Sink("save", path=recording.with_suffix(".rrd"))
    sink = parse_sink(sink) if isinstance(sink, str) else sink
    if sink.kind == "save":
        assert sink.path is not None
        _check_out(sink.path, force)
    trial = load(recording)
    track = None
    if predictions is not None:
        track = load_predictions(predictions)
    elif trial.predictions is not None:
        track = load_predictions(recording)
    if on_stage:
        on_stage("loaded")
    norm, offered = (None, None) if track is None else align_predictions(trial, track)
    res = send_trial(trial, sink, norm, offered, force=force)
    if on_stage:
        on_stage("sent")
    return res


def write_evaluation_view(
    trial: Trial | str | Path,
    predictions: np.ndarray,
    gamma: float,
    out: Path,
    merge_steps: int = sw.DEFAULT_MERGE_STEPS,
) -> Path:
    """The held-out trial of an evaluation (a recording or its decoded Trial) with its
    predictions (T, 4), not normalised, as an ``.rrd`` at ``out``, overwritten: the report's
    outputs were checked before."""
    t = trial if isinstance(trial, Trial) else load(trial)
    norm, offered = _normalise(t, predictions, gamma)
    send_trial(t, Sink("save", path=Path(out)), norm, offered, force=True, merge_steps=merge_steps)
    return Path(out)


# --------------------------------------------------------------------------------------------
# Live


class LiveView:
    """Streams trials into rerun while they are recorded or replayed.

    ``mode`` is ``spawn`` (start a viewer), ``serve[:HOST:PORT]`` (a gRPC server a viewer
    connects to, loopback by default) or ``save:PATH`` (an ``.rrd``; the second trial goes to
    ``PATH-2.rrd`` and so on). Feed it either the messages a recorder writes
    (:meth:`on_message`, the recorder's observer) or the steps a replay learns
    (:meth:`on_step`); both give the entities and layout of `dynswitch view`.

    Decoding and sending happen in a child process, so the caller's only cost is handing
    each message to a queue: the 50 Hz loop never waits for rerun, nor for the GIL of a
    thread that does. A failure there stops the streaming and is raised by :meth:`close`;
    the recording itself is never affected.
    """

    def __init__(
        self,
        mode: str,
        gamma: float | None = None,
        force: bool = False,
        interval_s: float = 0.1,
    ) -> None:
        self.sink = parse_sink(mode)
        self.gamma = gamma
        self.force = force
        self.interval_s = interval_s
        if self.sink.kind == "save":
            assert self.sink.path is not None
            _check_out(self.sink.path, force)
        self.paths: list[Path] = []  # files written in save mode, one per trial
        self.trials = 0
        self._queue: Any = None
        self._results: Any = None
        self._proc: Any = None
        self._last_trial: Trial | None = None
        self._closed = False
        self._start()

    def on_message(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """A serialized message as a recorder writes it; ``/task/events`` trial_start begins
        a new trial."""
        self._put(("msg", topic, data, log_time_ns))

    def on_step(self, trial: Trial, row: int, predictions: np.ndarray | None = None) -> None:
        """Step ``row`` of a decoded trial and the learner's predictions there (4,), not
        normalised (``gamma`` of the constructor normalises them). A new trial object
        begins a new trial (it is sent to the worker once)."""
        if trial is not self._last_trial:
            self._put(("trial", trial))
            self._last_trial = trial
        self._put(("step", row, None if predictions is None else np.array(predictions, float)))

    def _start(self) -> None:
        """Start the live process and wait until it has imported rerun, so that its start
        does not compete with the first steps of a trial."""
        import multiprocessing as mp
        import sys

        # fork starts at once; but once rerun runs here, its threads and locks must not be
        # copied into a child, so that child starts afresh
        fork = "fork" in mp.get_all_start_methods() and "rerun_bindings" not in sys.modules
        ctx = mp.get_context("fork" if fork else "spawn")
        self._queue = ctx.Queue()
        self._results = ctx.Queue()
        args = (self._queue, self._results, self.sink, self.gamma, self.force, self.interval_s)
        self._proc = ctx.Process(target=_live_main, args=args, name="rerun-live", daemon=True)
        self._proc.start()
        started = self._result()
        if started != "ready":
            self._proc.join()
            self._closed = True
            raise DynswitchError(f"rerun live view: {started[1]}")

    def _result(self) -> Any:
        while True:
            try:
                return self._results.get(timeout=0.5)
            except queue.Empty:
                if not self._proc.is_alive():
                    self._queue.cancel_join_thread()  # nobody reads what is left
                    code = self._proc.exitcode
                    raise DynswitchError(
                        f"the rerun live view ended early (exit code {code})"
                    ) from None

    def _put(self, item: Any) -> None:
        if self._closed:
            raise DynswitchError("the rerun live view is closed")
        if self._proc is None:
            self._start()
        self._queue.put(item)

    def close(self) -> None:
        """Wait until everything queued is sent, finish the last trial and disconnect (a
        served view stops serving). Raises a DynswitchError if the streaming failed."""
        if self._closed:
            return
        self._closed = True
        if self._proc is None:
            return
        self._queue.put(None)
        result: tuple[list[Path], int, str | None] = self._result()
        self._proc.join()
        self._queue.close()
        self.paths, self.trials, error = result
        if error is not None:
            raise DynswitchError(f"rerun live view failed: {error}")

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
            return
        try:
            self.close()
        except DynswitchError as e:  # the error in flight is the one to report
            log.warning("%s", e)


_NOTHING = ("nothing",)  # no item arrived before it was time to send


def _live_main(
    inbox: Any, results: Any, sink: Sink, gamma: float | None, force: bool, interval_s: float
) -> None:
    """The live view's process: take items until None, send every ``interval_s``, report
    (paths, trials, error) on ``results``."""
    import signal

    # Ctrl-C stops the recording in the parent; this process still sends what it was given
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import rerun  # noqa: F401 - the parent waits for this before its first step
    import rerun.blueprint  # noqa: F401

    try:
        worker = _LiveWorker(sink, gamma, force)
    except Exception as e:  # noqa: BLE001 - e.g. a port in use; raised in the parent
        results.put(("failed", str(e) or type(e).__name__))
        return
    results.put("ready")
    error: str | None = None
    done = False
    next_send = time.monotonic() + interval_s
    while not done:
        try:
            item = inbox.get(timeout=max(next_send - time.monotonic(), 0.0))
        except queue.Empty:
            item = _NOTHING
        if item is None:
            done = True
        elif error is None and item is not _NOTHING:
            try:
                worker.take(item)
            except Exception as e:  # noqa: BLE001 - reported to the caller by close()
                error = str(e) or type(e).__name__
        if error is None and (done or time.monotonic() >= next_send):
            try:
                worker.send(final=done)
            except Exception as e:  # noqa: BLE001
                error = str(e) or type(e).__name__
            next_send = time.monotonic() + interval_s
    try:
        worker.close()
    except Exception as e:  # noqa: BLE001
        error = error or str(e) or type(e).__name__
    results.put((worker.paths, worker.trials, error))


class _LiveWorker:
    """Turns queued items into trials of rerun recordings (runs in the live process)."""

    def __init__(self, sink: Sink, gamma: float | None, force: bool) -> None:
        self.sink = sink
        self.gamma = gamma
        self.force = force
        self.paths: list[Path] = []
        self.trials = 0
        self.host: Any = None
        if sink.kind == "serve":
            # a stream of its own holds the server, listening before the first step comes;
            # each trial's recording reaches viewers through it
            import rerun as rr

            self.host = rr.RecordingStream(
                APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=False
            )
            self.host.set_sinks(rr.GrpcServerSink(bind_ip=sink.host, port=sink.port))
        self.current: _LiveTrial | None = None
        self.trial: Trial | None = None

    def take(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "msg":
            _, topic, data, t = item
            if topic == topics.EVENTS:
                from ..schemas import events_pb2

                ev = events_pb2.TaskEvent()
                ev.ParseFromString(data)
                if ev.kind == events_pb2.TASK_EVENT_KIND_TRIAL_START:
                    self._begin(ev.text or f"trial {self.trials + 1}", t, (), None)
            if self.current is None:
                self._begin(f"trial {self.trials + 1}", t, (), None)
            assert self.current is not None
            self.current.add_message(topic, data, t)
        elif kind == "trial":
            self.trial = item[1]
            t = self.trial
            self._begin(t.name, int(t.log_time_ns[0]), t.emg_channels, t)
        else:
            _, row, p = item
            assert self.current is not None
            self.current.add_step(row, p)

    def send(self, final: bool = False) -> None:
        if self.current is not None:
            self.current.send(final)

    def _begin(self, name: str, t0: int, channels: tuple[str, ...], trial: Trial | None) -> None:
        self._end_trial()
        self.trials += 1
        sink = self.sink
        if sink.kind == "save":
            assert sink.path is not None
            p = sink.path
            if self.trials > 1:
                p = p.with_name(f"{p.stem}-{self.trials}{p.suffix}")
                _check_out(p, self.force)
            p.parent.mkdir(parents=True, exist_ok=True)
            sink = Sink("save", path=p)
            self.paths.append(p)
        self.current = _LiveTrial(self, sink, name, t0, channels, trial)

    def _end_trial(self) -> None:
        cur, self.current = self.current, None
        if cur is None:
            return
        cur.send(final=True)
        if cur.rec is None:
            return
        cur.rec.flush()
        cur.rec.disconnect()

    def close(self) -> None:
        self._end_trial()
        if self.host is not None:
            self.host.flush()
            self.host.disconnect()
            self.host = None


_ENUM_TO_JOINT = np.array([-1, 0, 1, 2, 3])


class _LiveTrial:
    """One trial of a live view: assembles rows from messages or replay steps and sends."""

    def __init__(
        self,
        view: _LiveWorker,
        sink: Sink,
        name: str,
        t0: int,
        channels: tuple[str, ...],
        trial: Trial | None,
    ) -> None:
        self.view = view
        self.sink = sink
        self.name = name
        self.t0 = t0
        self.trial = trial
        self.channels = channels
        self.tracker = DecisionTracker()
        self.rec: Any = None
        self.sender: _Sender | None = None
        # rows from messages: log time -> parts of the step
        self.parts: dict[int, dict[str, Any]] = {}
        self.newest = t0
        self.emg: list[tuple[int, int, np.ndarray, int]] = []  # (time, step, samples, gap)
        self.events: list[tuple[int, int, str, int, str]] = []
        self.rate_hz = topics.EMG_RATE_HZ
        # rows from a replay
        self.rows: list[int] = []
        self.preds: list[np.ndarray | None] = []
        self.last_event_ns: int | None = None
        self.blocks: dict[int, int] | None = None

    def _connect(self) -> _Sender:
        if self.sender is None:
            hosted = self.view.host is not None
            self.rec = _stream(self.sink, blueprint(self.channels), hosted=hosted)
            self.sender = _Sender(self.rec, self.channels, self.name)
            if self.trial is not None:
                _send_properties(self.rec, self.trial)
        return self.sender

    # from messages (a recorder's observer)

    def add_message(self, topic: str, data: bytes, t: int) -> None:
        self.newest = max(self.newest, t)
        if topic == topics.EMG:
            from ..schemas import emg_pb2

            m = emg_pb2.EmgBlock()
            m.ParseFromString(data)
            if not self.channels:
                self.channels = tuple(m.channel_names)
            self.rate_hz = m.sample_rate_hz or self.rate_hz
            n = m.samples_per_channel
            a = np.asarray(m.samples, dtype=np.float32).reshape(-1, n) if n else None
            if a is not None:
                self.emg.append((t - self.t0, int(m.step), a, int(m.gap_samples)))
            return
        if topic == topics.EVENTS:
            from ..schemas import events_pb2

            ev = events_pb2.TaskEvent()
            ev.ParseFromString(data)
            kind = events_pb2.TaskEventKind.Name(ev.kind).removeprefix("TASK_EVENT_KIND_")
            self.events.append((t - self.t0, int(ev.step), kind.lower(), int(ev.ball), ev.text))
            return
        cls = topics.MESSAGE_TYPES.get(topic)
        if cls is None:
            return
        m = cls()
        m.ParseFromString(data)
        self.parts.setdefault(t, {})[topic] = m

    def _rows_from_messages(self, final: bool) -> StepBatch | None:
        ready = sorted(t for t in self.parts if final or t < self.newest)
        rows = []
        for t in ready:
            p = self.parts.pop(t)
            if topics.SIGNALS in p and topics.CONTROL in p:
                rows.append((t, p))
        emg, self.emg = self.emg, []
        events, self.events = self.events, []
        if not rows and not emg and not events:
            return None
        n = len(rows)
        names = catalogue.SIGNAL_NAMES
        b = StepBatch(
            time_ns=np.array([t - self.t0 for t, _ in rows], dtype=np.int64),
            step=np.array([p[topics.SIGNALS].step for _, p in rows], dtype=np.int64),
            activity=np.array(
                [_jv(p[topics.SIGNALS].activity) for _, p in rows], dtype=np.float64
            ).reshape(n, 4),
            selected=np.array(
                [_ENUM_TO_JOINT[min(max(p[topics.CONTROL].selected_joint, 0), 4)] for _, p in rows],
                dtype=np.int64,
            ),
            order_in_force=np.array(
                [_order4(p[topics.CONTROL].switching_order) for _, p in rows], dtype=np.int64
            ).reshape(n, 4),
            presses=np.array([p[topics.CONTROL].switch_presses for _, p in rows], dtype=np.int64),
            raw=np.array(
                [[getattr(p[topics.SIGNALS].raw, s) for s in names] for _, p in rows]
            ).reshape(n, len(names)),
            events=events,
        )
        if all(topics.SERVOS in p for _, p in rows):
            b.servo = np.array([_registers(p[topics.SERVOS]) for _, p in rows]).reshape(n, 4, 8)
        if n and all(topics.PREDICTIONS in p for _, p in rows):
            b.normalised = np.array([_jv(p[topics.PREDICTIONS].normalised) for _, p in rows])
            b.offered = np.array([_order4(p[topics.PREDICTIONS].switching_order) for _, p in rows])
        if emg:
            b.emg = np.concatenate([a for _, _, a, _ in emg], axis=1)
            sizes = np.array([a.shape[1] for _, _, a, _ in emg], dtype=np.int64)
            b.emg_time_ns, b.emg_step = _emg_sample_times(
                np.array([e[0] for e in emg], dtype=np.int64),
                np.array([e[1] for e in emg], dtype=np.int64),
                sizes,
                self.rate_hz,
            )
            b.emg_gaps = [(t, s, g) for t, s, _, g in emg if g > 0]
        return b

    # from a replay (decoded trial and predictions)

    def add_step(self, row: int, p: np.ndarray | None) -> None:
        self.rows.append(row)
        self.preds.append(p)

    def _rows_from_trial(self, gamma: float | None) -> StepBatch | None:
        if not self.rows:
            return None
        trial = self.trial
        assert trial is not None
        rows = np.array(self.rows, dtype=np.int64)
        norm = offered = None
        if all(p is not None for p in self.preds) and gamma is not None:
            from ..learn import switching_orders

            P = np.array(self.preds, dtype=np.float64)
            norm = np.full((trial.steps, 4), np.nan)
            offered = np.full((trial.steps, 4), -1, dtype=np.int64)
            norm[rows] = P * (1.0 - gamma)
            offered[rows] = switching_orders(P, trial.selected[rows].astype(np.int64))
        # events from the first replayed step on, then those after the previous batch
        after = self.last_event_ns
        if after is None:
            after = int(trial.log_time_ns[rows[0]]) - 1
        b = batch_from_trial(trial, norm, offered, rows, events_after_ns=after, decisions=False)
        self.last_event_ns = int(trial.log_time_ns[rows[-1]])
        self.rows, self.preds = [], []
        return b

    def send(self, final: bool) -> None:
        """Send the rows assembled so far (all of them when ``final``)."""
        if self.trial is None and not self.channels and not final and self.sender is None:
            return  # the layout needs the EMG channels: wait for the first block
        if self.trial is not None:
            b = self._rows_from_trial(self.view.gamma)
        else:
            b = self._rows_from_messages(final)
        if b is not None:
            for i in range(b.steps):
                info = (
                    int(b.time_ns[i]),
                    int(b.step[i]),
                    _row(b.normalised, i),
                    _row(b.offered, i),
                )
                b.decisions += [_live_decision(c) for c in self.tracker.update(b.activity[i], info)]
        if final:
            cases = self.tracker.finish()
            if cases:
                b = b or _empty_batch()
                b.decisions += [_live_decision(c) for c in cases]
        if b is None:
            return
        self._connect().send(b)


def _row(a: np.ndarray | None, i: int) -> np.ndarray | None:
    return None if a is None else a[i]


def _live_decision(case: tuple[Any, int, int]) -> Decision:
    (t, step, norm, offered), current, nxt = case
    if norm is None or offered is None or offered[0] < 0:
        return Decision(t, step, current, nxt, None, None)
    o = tuple(int(j) for j in offered)
    return Decision(t, step, current, nxt, o, float(norm[o[0]]))


def _empty_batch() -> StepBatch:
    z = np.zeros(0, dtype=np.int64)
    return StepBatch(
        time_ns=z,
        step=z,
        activity=np.zeros((0, 4)),
        selected=z,
        order_in_force=np.zeros((0, 4), dtype=np.int64),
        presses=z,
        raw=np.zeros((0, catalogue.N_SIGNALS)),
    )


def _jv(v: Any) -> tuple[float, float, float, float]:
    return (v.shoulder, v.elbow, v.wrist, v.hand)


def _order4(order: Any) -> list[int]:
    o = [int(_ENUM_TO_JOINT[min(max(j, 0), 4)]) for j in order][:4]
    return o + [-1] * (4 - len(o))


def _registers(m: Any) -> list[list[int]]:
    out = [[0] * 8 for _ in range(4)]
    for j, s in enumerate(m.servos[:4]):
        out[j] = [
            s.present_position,
            s.present_speed,
            s.present_load,
            s.present_voltage,
            s.present_temperature,
            int(s.moving),
            s.error_bits,
            int(s.ok),
        ]
    return out
