"""Rerun views of a trial: predictions against activity, and the whole rig stream.

One layout for every way a trial reaches rerun: a recording (and its predictions) written to
an ``.rrd`` file or sent to a viewer (`dynswitch view`), the held-out trial of an evaluation,
and a trial streamed live while it is recorded or replayed (``dynswitch.analysis.views.live``).
All of them go through :class:`StepBatch` and the same :class:`Sender`, so a live viewer and a file
hold the same entities:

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

import contextlib
import logging
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ... import outputs
from ...outputs import check_not_inputs, os_error, output_dir, replacing
from ...replay.recording import PredictionTrack, Trial, load, load_predictions
from ...schemas import catalogue, topics
from ...schemas.ax12 import DIRECTION_BIT
from ...schemas.catalogue import JOINTS
from ...schemas.errors import DynswitchError, ReadError, RecordingError
from .. import switching as sw

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

log = logging.getLogger(__name__)

APPLICATION_ID = "dynswitch"
SERVE_LINGER_S = 1.0
"""A served view keeps serving this long after it is closed, seconds, so that connected
viewers take the tail of what the server holds."""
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


def shading_path(joint: str) -> str:
    return f"joints/{joint}/shading"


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
    out = [activity_path(j) for j in JOINTS] + [shading_path(j) for j in JOINTS]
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


def emg_sample_times(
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
        tt, ss = emg_sample_times(bt[keep] - t0, block_step[keep], sizes[keep], trial.emg_rate_hz)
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


# --------------------------------------------------------------------------------------------
# The layout


TABS = ("switching", "EMG", "servos and force")
"""The blueprint's tabs, in order."""
PREDICTION_TOP_LIVE = 0.5
"""Height of the joint views' activity shading in a live view, whose predictions are not
known in advance (p_j (1 - gamma) of the paper's learner stays below it on our trials)."""


def prediction_top(normalised: np.ndarray | None) -> float:
    """The height the joint views give their panel (as the paper's Fig. 5 scales the
    predictions to it): the largest normalised prediction of the trial, over every joint,
    rounded up to 0.05; 1 without predictions."""
    if normalised is None:
        return 1.0
    v = np.asarray(normalised, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0 or float(v.max()) <= 0.0:
        return 1.0
    return float(min(1.0, np.ceil(float(v.max()) / 0.05 - 1e-9) * 0.05))


def blueprint(
    channels: tuple[str, ...],
    duration_s: float | None = None,
    top: float = 1.0,
    active_tab: int | str = 0,
    collapse_panels: bool = False,
) -> rrb.Blueprint:
    """The default layout: tab "switching" (the four joint views of Fig. 5, the selected
    joint and switching orders as states, the event log), tab "EMG" (raw and MAV per channel)
    and tab "servos and force" (one view per servo quantity, all joints, and the grip force).

    Every plot queries the whole trial; with ``duration_s`` (a view of a file) each shows
    0..duration at open, not a window around the time cursor. ``top`` is the joint views'
    height: the activity shading is drawn at it, the predictions under it (see
    :func:`prediction_top`). ``active_tab`` (index or name of :data:`TABS`) is the tab shown
    at open; ``collapse_panels`` hides the viewer's side and time panels.
    """
    import rerun.blueprint as rrb

    everything = rrb.VisibleTimeRange(
        TIME,
        start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.infinite(),
    )
    axis = None
    if duration_s is not None and duration_s > 0:
        axis = rrb.TimeAxis(
            view_range=rrb.TimeRange(
                start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                end=rrb.TimeRangeBoundary.absolute(seconds=float(duration_s)),
            )
        )

    def series(**kw: Any) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(time_ranges=everything, axis_x=axis, **kw)

    joint_views = [
        series(
            origin=f"joints/{j}",
            contents=["$origin/shading", "$origin/prediction", "$origin/decision"],
            name=f"{j}: p(1-gamma) (line), activity r_j (shading), decision points (markers)",
            axis_y=rrb.ScalarAxis(range=(-0.04 * top, 1.08 * top)),
            plot_legend=rrb.PlotLegend(visible=False),
        )
        for j in FIG5_JOINTS
    ]
    states = rrb.StateTimelineView(
        origin="/",
        contents=[SELECTED, ORDER_IN_FORCE, LEARNED_ORDER],
        name="selected joint and switching orders",
        time_ranges=everything,
        time_view=axis,
    )
    events = rrb.TextLogView(origin="events", name="events")
    switching = rrb.Horizontal(
        rrb.Vertical(*joint_views, states, row_shares=[1, 1, 1, 1, 0.9]),
        events,
        column_shares=[3, 1],
        name=TABS[0],
    )
    emg = rrb.Vertical(
        *[series(origin=f"emg/{c}", name=f"EMG {c} (V): raw and MAV") for c in channels],
        name=TABS[1],
    )
    servos = rrb.Grid(
        *[series(origin=f"servos/{q}", name=t) for q, t in SERVO_QUANTITIES.items()],
        series(origin="force", name="grip force (V)"),
        grid_columns=2,
        name=TABS[2],
    )
    if isinstance(active_tab, str):
        if active_tab not in TABS:
            raise DynswitchError(f"no tab {active_tab!r}; the tabs are {', '.join(TABS)}")
        active_tab = TABS.index(active_tab)
    return rrb.Blueprint(
        rrb.Tabs(switching, emg, servos, active_tab=active_tab),
        rrb.TimePanel(
            timeline=TIME, play_state="paused", state="collapsed" if collapse_panels else None
        ),
        collapse_panels=collapse_panels,
    )


# --------------------------------------------------------------------------------------------
# Sending


class Sender:
    """Sends batches of one trial to a recording stream; remembers what state changes need."""

    def __init__(
        self, rec: rr.RecordingStream, channels: tuple[str, ...], name: str, top: float = 1.0
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.top = float(top)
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
                rr.SeriesLines(colors=[c], names=f"{j} activity", interpolation_mode="StepAfter"),
            )
            self._static(
                shading_path(j),
                rr.SeriesLines(
                    colors=[(*c, 90)],
                    widths=6.0,
                    names=f"{j} activity (shading)",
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
            self._scalars(shading_path(name), t, s, b.activity[:, j] * self.top)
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


def open_stream(sink: Sink, bp: rrb.Blueprint, hosted: bool) -> rr.RecordingStream:
    """A new recording (one per trial) connected to ``sink``. With ``hosted`` a gRPC server
    of an earlier stream is already listening at the sink's address."""
    import rerun as rr

    if sink.kind == "save":
        raise DynswitchError("a saved view is written by RrdWriter, not a rerun file sink")
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=True)
    if sink.kind == "spawn":
        rec.spawn(port=sink.port, default_blueprint=bp)
    elif hosted:
        rec.set_sinks(rr.GrpcSink(sink.url), default_blueprint=bp)
    else:
        rec.set_sinks(rr.GrpcServerSink(bind_ip=sink.host, port=sink.port), default_blueprint=bp)
    return rec


class RrdWriter:
    """A rerun recording written to ``path`` as an .rrd by us, when it is closed.

    rerun's own file sink (``RecordingStream.save``) logs a failed write (a full disk) and
    then waits for ever in ``flush()``; here the stream is encoded in memory and written by
    :meth:`close` in one piece (read in several pieces while sending, the file fails rerun's
    CRC check), so a failed write is an ``OSError`` of ours: one line naming ``shown_as``
    (default ``path``).
    """

    def __init__(self, path: Path, bp: rrb.Blueprint, shown_as: Path | None = None) -> None:
        import rerun as rr

        self.path = Path(path)
        self.shown_as = Path(shown_as) if shown_as is not None else self.path
        self.failed: RecordingError | None = None
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise os_error(self.shown_as, e) from None
        self.rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=True
        )
        self._stream = rr.binary_stream(recording=self.rec)
        self.rec.send_blueprint(bp, make_active=False, make_default=True)

    def drain(self, flush: bool = False) -> None:
        """Append what the stream has encoded (all that was sent, with ``flush``)."""
        data = self._stream.read(flush=flush)
        if data and self.failed is None:
            try:
                self._file.write(data)
                self._file.flush()
            except OSError as e:
                self.failed = os_error(self.shown_as, e)
                raise self.failed from None

    def close(self) -> None:
        """Write the rest and close the file; raises the first failed write, if any."""
        try:
            self.drain(flush=True)
            self.rec.disconnect()
            self.drain()
        finally:
            with contextlib.suppress(OSError):
                self._file.close()
        if self.failed is not None:
            raise self.failed


def check_output(path: Path, force: bool) -> None:
    """The rule of :func:`dynswitch.outputs.check_output` (kept here for the view's callers)."""
    outputs.check_output(path, force)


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
        """Flush and disconnect (a served view stops serving, ``SERVE_LINGER_S`` later)."""
        if self._rec is not None:
            self._rec.flush()
            if self.url is not None:
                time.sleep(SERVE_LINGER_S)
            self._rec.disconnect()
            self._rec = None


def align_predictions(trial: Trial, track: PredictionTrack) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a predictions track that belong to ``trial``'s steps (by log time):
    normalised (T, 4) and order (T, 4); steps without a prediction are NaN and -1.

    Predictions made from another recording (by content: see :mod:`.provenance`) are
    refused, whether from `dynswitch replay` or recorded on another rig run.
    """
    from ..provenance import check_predictions_for

    check_predictions_for(trial.path, track)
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
    from ...learn import switching_orders

    P = np.asarray(predictions, dtype=np.float64)
    if P.shape != (trial.steps, 4):
        raise DynswitchError(f"predictions are {P.shape}, the trial has {trial.steps} steps")
    return P * (1.0 - gamma), switching_orders(P, trial.selected.astype(np.int64))


def trial_span_s(trial: Trial) -> float:
    """Seconds from the trial's first step to the end of its last, on the ``time`` timeline."""
    if trial.steps == 0:
        return 0.0
    return float(trial.log_time_ns[-1] - trial.log_time_ns[0] + topics.STEP_NS) / 1e9


def send_trial(
    trial: Trial,
    sink: Sink | str,
    normalised: np.ndarray | None = None,
    offered: np.ndarray | None = None,
    force: bool = False,
    merge_steps: int = sw.DEFAULT_MERGE_STEPS,
    tab: int | str = 0,
    collapse_panels: bool = False,
) -> ViewResult:
    """Build the view of a decoded trial and send it to ``sink``.

    ``normalised`` (T, 4) are the time-normalised predictions p_j (1 - gamma) and
    ``offered`` (T, 4) the learner's order at each step (both or neither). A saved view is
    written (by an :class:`RrdWriter`) to a temporary file and renamed when complete, so an
    existing file is either kept or replaced whole; spawned and served views stay connected
    until ``close()``. ``tab`` and ``collapse_panels`` go to :func:`blueprint`.
    """
    sink = parse_sink(sink) if isinstance(sink, str) else sink
    if (normalised is None) != (offered is None):
        raise DynswitchError("predictions need both their normalised values and their orders")
    batch = batch_from_trial(trial, normalised, offered, merge_steps=merge_steps)
    top = prediction_top(normalised)
    bp = blueprint(
        trial.emg_channels,
        duration_s=trial_span_s(trial),
        top=top,
        active_tab=tab,
        collapse_panels=collapse_panels,
    )
    result = ViewResult(
        trial=trial.name,
        steps=batch.steps,
        emg_samples=0,
        decisions=len(batch.decisions),
        predictions=normalised is not None,
    )
    if sink.kind != "save":
        rec = open_stream(sink, bp, hosted=False)
        sender = Sender(rec, trial.emg_channels, trial.name, top=top)
        send_properties(rec, trial)
        sender.send(batch)
        rec.flush()
        result.emg_samples = sender.emg_samples
        result.url = sink.url if sink.kind == "serve" else None
        result._rec = rec
        return result
    assert sink.path is not None
    out = sink.path
    check_output(out, force)
    with replacing(out) as tmp:
        writer = RrdWriter(tmp, bp, shown_as=out)
        try:
            sender = Sender(writer.rec, trial.emg_channels, trial.name, top=top)
            send_properties(writer.rec, trial)
            sender.send(batch)
        finally:
            writer.close()
    result.emg_samples = sender.emg_samples
    result.path = out
    return result


def send_properties(rec: rr.RecordingStream, trial: Trial) -> None:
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
    tab: int | str = 0,
    collapse_panels: bool = False,
) -> ViewResult:
    """`dynswitch view`: a recording and, optionally, a predictions file to ``sink`` (by
    default saved beside the recording as ``.rrd``). Without a predictions file, the
    recording's own /learn/predictions (from a learner on the rig) are used when present.
    ``tab`` and ``collapse_panels`` go to :func:`blueprint`."""
    recording = Path(recording)
    if sink is None:
        sink = Sink("save", path=recording.with_suffix(".rrd"))
    sink = parse_sink(sink) if isinstance(sink, str) else sink
    if sink.kind == "save":
        assert sink.path is not None
        check_not_inputs([sink.path], [recording, predictions])
        check_output(sink.path, force)
        output_dir(sink.path.parent)  # before the work, not after it
    trial = load(recording)
    track = None
    if predictions is not None:
        track = load_predictions(predictions)
    elif trial.predictions is not None:
        track = load_predictions(recording)
    if on_stage:
        on_stage("loaded")
    norm, offered = (None, None) if track is None else align_predictions(trial, track)
    res = send_trial(
        trial, sink, norm, offered, force=force, tab=tab, collapse_panels=collapse_panels
    )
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
