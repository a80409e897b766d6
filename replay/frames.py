"""The replay engine: recordings -> one frame per 50 Hz step, in log-time order.

Several recordings are merged by log time with a stable tie-break (file order first), so the
same files always give the same frames in the same order. Pacing is optional: as fast as
possible by default, or ``rate`` x real time on the monotonic clock.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..schemas import topics
from ..schemas.errors import ReadError
from .recording import Trial, load


@dataclass(frozen=True)
class Frame:
    """One 50 Hz step of one recording."""

    file_index: int
    step: int
    log_time_ns: int
    signals: np.ndarray  # (32,) normalised
    activity: np.ndarray  # (4,) joint activity r_j
    selected: int
    order_in_force: np.ndarray  # (4,)
    emg: np.ndarray | None  # (channels, 40) volts, or None without /rig/emg
    events: tuple[tuple[str, int, str], ...]  # (kind, ball, text) at this step


def time_slice(trial: Trial, start_s: float | None, end_s: float | None) -> slice:
    """Rows of ``trial`` between ``start_s`` and ``end_s`` seconds from its first step."""
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise ReadError("--end must be after --start")
    t0 = int(trial.log_time_ns[0])
    lo = 0 if start_s is None else int(np.searchsorted(trial.log_time_ns, t0 + start_s * 1e9))
    hi = (
        trial.steps
        if end_s is None
        else int(np.searchsorted(trial.log_time_ns, t0 + end_s * 1e9, side="left"))
    )
    return slice(lo, hi)


def trial_frames(trial: Trial, file_index: int, rows: slice | None = None) -> Iterator[Frame]:
    """Frames of one decoded trial (optionally a slice of its rows)."""
    rows = rows or slice(0, trial.steps)
    by_step: dict[int, list[tuple[str, int, str]]] = {}
    for t_ns, _step, kind, ball, text in trial.events:
        i = int(np.searchsorted(trial.log_time_ns, t_ns))
        by_step.setdefault(min(i, trial.steps - 1), []).append((kind, ball, text))
    n_emg = topics.EMG_BLOCK
    for i in range(*rows.indices(trial.steps)):
        emg = None
        if trial.emg is not None and trial.emg.shape[1] >= (i + 1) * n_emg:
            emg = trial.emg[:, i * n_emg : (i + 1) * n_emg]
        yield Frame(
            file_index=file_index,
            step=int(trial.step[i]),
            log_time_ns=int(trial.log_time_ns[i]),
            signals=trial.signals[i],
            activity=trial.activity[i],
            selected=int(trial.selected[i]),
            order_in_force=trial.order_in_force[i],
            emg=emg,
            events=tuple(by_step.get(i, ())),
        )


def frames(
    paths: Sequence[str | Path],
    start_s: float | None = None,
    end_s: float | None = None,
    rate: float | None = None,
) -> Iterator[Frame]:
    """Frames of several recordings merged in log-time order (ties: file order).

    ``start_s``/``end_s`` select a range of each trial, in seconds from its start. ``rate``
    paces the frames at that multiple of real time (None: as fast as possible).
    """
    if rate is not None and rate <= 0:
        raise ReadError("--rate must be positive")
    trials = [load(p) for p in paths]
    streams = [trial_frames(t, k, time_slice(t, start_s, end_s)) for k, t in enumerate(trials)]
    merged = heapq.merge(*streams, key=lambda f: (f.log_time_ns, f.file_index))
    if rate is None:
        yield from merged
        return
    pacer = Pacer(rate)
    for f in merged:
        pacer.wait(f.log_time_ns)
        yield f


class Pacer:
    """Holds frames back so that log time advances at ``rate`` x wall time.

    A jump in log time of more than ``max_gap_s`` (the pause between two trials) is not
    waited out: the schedule starts again from the frame after it.
    """

    def __init__(self, rate: float, max_gap_s: float = 1.0) -> None:
        self.rate = rate
        self.max_gap_ns = int(max_gap_s * 1e9)
        self._t0_wall: int | None = None
        self._t0_log = 0
        self._last_log = 0

    def wait(self, log_time_ns: int) -> None:
        now = time.monotonic_ns()
        jump = log_time_ns - self._last_log
        self._last_log = log_time_ns
        if self._t0_wall is None or jump < 0 or jump > self.max_gap_ns:
            self._t0_wall, self._t0_log = now, log_time_ns
            return
        due = self._t0_wall + (log_time_ns - self._t0_log) / self.rate
        if due > now:
            time.sleep((due - now) / 1e9)
