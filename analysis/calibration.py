"""The simulated user's statistics under a fixed order, beside the paper's (docs/calibration.md).

These are the only figures the simulator is calibrated to. They describe the subject under the
expert order, derived from Sec. V of the paper by arithmetic; the learned order's figures are
what the software has to find, and nothing here looks at them.

Every statistic is measured from recordings by the same movement and case code the evaluation
uses (:func:`analysis.switching.user_movements`, :func:`analysis.switching.switching_cases`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import switching as sw

STEP_S = 0.02


@dataclass(frozen=True)
class Target:
    """One calibration target: the paper's value and the tolerance we hold the simulator to."""

    value: float
    tolerance: float
    unit: str
    source: str

    def holds(self, measured: float) -> bool:
        return bool(abs(measured - self.value) <= self.tolerance)


TARGETS: dict[str, Target] = {
    "transition_1_press_s": Target(1.09, 0.10, "s", "Sec. V: mean switching time, 1 press"),
    "transition_2_presses_s": Target(1.75, 0.10, "s", "Sec. V: mean switching time, 2 presses"),
    "transition_3_presses_s": Target(2.21, 0.10, "s", "Sec. V: mean switching time, 3 presses"),
    "trial_length_s": Target(124.0, 12.0, "s", "Sec. V: 20.7 min over 10 trials"),
    "cases_per_trial": Target(38.6, 4.0, "cases", "Sec. V: 386 cases over 10 trials"),
    "switching_share": Target(0.50, 0.05, "of trial time", "Sec. V: 10.4 of 20.7 min"),
    "press_share_1": Target(0.47, 0.07, "of cases", "Sec. V: expert order 23 points below 70%"),
    "press_share_2": Target(0.25, 0.07, "of cases", "Sec. V: solved from E[T] = 1.57 s"),
    "press_share_3": Target(0.28, 0.07, "of cases", "Sec. V: solved from E[T] = 1.57 s"),
}
"""Targets and tolerances; docs/calibration.md says how each was derived."""


@dataclass
class TrialCases:
    """What calibration needs of one trial: its cases, when each next movement started, and
    how many presses the list in force needed for each."""

    duration_s: float
    cases: list[sw.SwitchingCase]
    next_start: list[int]  # first step of the next movement, per case
    presses_needed: list[int]  # forward distance in the list in force at the decision (1-3)
    excluded: dict[str, int]


def trial_cases(
    activity: np.ndarray,
    commanded: np.ndarray,
    order_in_force: np.ndarray,
    duration_s: float,
    merge_steps: int = sw.DEFAULT_MERGE_STEPS,
) -> TrialCases:
    """Cases of one recording. ``order_in_force`` is (T, J): the list in force at each step,
    rotated to start at the selected joint (the display's view)."""
    moves, excluded = sw.user_movements(activity, commanded, merge_steps)
    cases, starts, needed = [], [], []
    for a, b in zip(moves, moves[1:], strict=False):
        if a.joint == b.joint:
            continue
        cases.append(sw.SwitchingCase(a.joint, b.joint, a.end))
        starts.append(b.start)
        row = [int(v) for v in order_in_force[a.end]]
        needed.append(row.index(b.joint) if b.joint in row else 0)
    return TrialCases(duration_s, cases, starts, needed, excluded)


def measure(trials: list[TrialCases]) -> dict[str, float]:
    """The calibration statistics over ``trials`` (keys of :data:`TARGETS`)."""
    gaps: dict[int, list[float]] = {1: [], 2: [], 3: []}
    switching_s = 0.0
    n_cases = 0
    for t in trials:
        for c, start, n in zip(t.cases, t.next_start, t.presses_needed, strict=True):
            gap = (start - c.decision) * STEP_S
            switching_s += gap
            n_cases += 1
            if n in gaps:
                gaps[n].append(gap)
    total_s = sum(t.duration_s for t in trials)
    counted = sum(len(v) for v in gaps.values())
    out = {
        "transition_1_press_s": _mean(gaps[1]),
        "transition_2_presses_s": _mean(gaps[2]),
        "transition_3_presses_s": _mean(gaps[3]),
        "trial_length_s": total_s / len(trials) if trials else float("nan"),
        "cases_per_trial": n_cases / len(trials) if trials else float("nan"),
        "switching_share": switching_s / total_s if total_s else float("nan"),
    }
    for k in (1, 2, 3):
        out[f"press_share_{k}"] = len(gaps[k]) / counted if counted else float("nan")
    return out


def _mean(v: list[float]) -> float:
    return float(np.mean(v)) if v else float("nan")


def report(trials: list[TrialCases]) -> dict[str, object]:
    """The ``calibration`` block of report.json: each statistic beside its target."""
    m = measure(trials)
    stats = {
        k: {
            "measured": round(m[k], 6),
            "target": t.value,
            "tolerance": t.tolerance,
            "unit": t.unit,
            "holds": t.holds(m[k]),
        }
        for k, t in TARGETS.items()
    }
    return {
        "transition_s_by_presses": [stats[k]["measured"] for k in _TRANSITIONS],
        "trial_length_s": stats["trial_length_s"]["measured"],
        "cases_per_trial": stats["cases_per_trial"]["measured"],
        "switching_share": stats["switching_share"]["measured"],
        "press_shares": [stats[f"press_share_{k}"]["measured"] for k in (1, 2, 3)],
        "targets": {
            "transition_s_by_presses": [TARGETS[k].value for k in _TRANSITIONS],
            "trial_length_s": TARGETS["trial_length_s"].value,
            "cases_per_trial": TARGETS["cases_per_trial"].value,
            "switching_share": TARGETS["switching_share"].value,
            "press_shares": [TARGETS[f"press_share_{k}"].value for k in (1, 2, 3)],
        },
        "statistics": stats,
        "trials": len(trials),
    }


def excluded_runs(trials: list[TrialCases]) -> dict[str, int]:
    """Activity runs left out of the cases, summed over ``trials``, by reason."""
    out: dict[str, int] = {}
    for t in trials:
        for k, v in t.excluded.items():
            out[k] = out.get(k, 0) + v
    return out


_TRANSITIONS = ("transition_1_press_s", "transition_2_presses_s", "transition_3_presses_s")
