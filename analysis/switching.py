"""Movements, switching cases and the switching metric of Sec. IV-C and V.

Definitions (docs/paper.md, "Our definitions where the paper is silent"):

- a *movement* of joint j is a maximal run of steps with r_j = 1, gaps shorter than the merge
  window not ending it, that the user made: the controller commanded joint j during it (as
  the paper counts movements made by the user; runs of a joint nobody drove, such as servos
  settling at the start of a trial, are left out and counted);
- a *switching case* is a pair of consecutive movements of different joints; its *decision
  point* is the step at which the first movement ends;
- under a fixed cyclic list the cost of a case is the forward distance from the current joint
  to the next one (1-3 presses); under the learned order it is the rank of the next joint in
  the order formed at the decision point, current joint last (1-3);
- the best fixed order is the best of the 3! = 6 distinct cyclic orders of the four joints.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

DEFAULT_MERGE_STEPS = 5  # 0.1 s at 50 Hz
COMMAND_LEAD_STEPS = 3  # a servo's first active step may follow its command by this many
SWITCH_COST_S = (1.09, 1.75, 2.21)  # Sec. V: mean switching time for 1, 2, 3 switch actions


@dataclass(frozen=True)
class Movement:
    joint: int
    start: int  # first step with activity
    end: int  # last step with activity (inclusive)


@dataclass(frozen=True)
class SwitchingCase:
    current: int  # joint of the movement that ended
    next: int  # joint the user moved next
    decision: int  # step at which the current movement ended


def movements(activity: np.ndarray, merge_steps: int = DEFAULT_MERGE_STEPS) -> list[Movement]:
    """Movements from joint activity (T, J) in {0, 1}, ordered by start (then joint)."""
    act = np.asarray(activity) > 0.5
    out: list[Movement] = []
    for j in range(act.shape[1]):
        a = act[:, j].astype(np.int8)
        d = np.diff(np.concatenate(([0], a, [0])))
        starts = np.flatnonzero(d == 1)
        ends = np.flatnonzero(d == -1) - 1
        if len(starts) == 0:
            continue
        s0, e0 = starts[0], ends[0]
        for s, e in zip(starts[1:], ends[1:], strict=True):
            if s - e0 - 1 < merge_steps:
                e0 = e
            else:
                out.append(Movement(j, int(s0), int(e0)))
                s0, e0 = s, e
        out.append(Movement(j, int(s0), int(e0)))
    out.sort(key=lambda m: (m.start, m.joint))
    return out


def user_movements(
    activity: np.ndarray,
    commanded: np.ndarray,
    merge_steps: int = DEFAULT_MERGE_STEPS,
    lead_steps: int = COMMAND_LEAD_STEPS,
) -> tuple[list[Movement], dict[str, int]]:
    """The movements the user made, and the activity runs left out, counted by reason.

    A movement is the user's when the controller commanded that joint (``commanded``, (T, J)
    rad/s, non-zero only for the selected joint under the user's EMG) at some step from
    ``lead_steps`` before its first active step to its last. Runs the user never commanded are
    left out: ``"startup"`` for those that end before the user's first command of any joint
    (servos settling at the start of a trial), ``"uncommanded"`` for the rest (a joint carried
    or pushed while another was driven).
    """
    cmd = np.asarray(commanded) != 0.0
    runs = movements(activity, merge_steps)
    T = cmd.shape[0]
    # cumulative command counts per joint: a run [s, e] was commanded iff the count rises
    counts = np.vstack([np.zeros((1, cmd.shape[1]), np.int64), np.cumsum(cmd, axis=0)])
    any_cmd = np.flatnonzero(cmd.any(axis=1))
    first_cmd = int(any_cmd[0]) if len(any_cmd) else T
    kept: list[Movement] = []
    excluded = {"startup": 0, "uncommanded": 0}
    for m in runs:
        a = max(0, m.start - lead_steps)
        b = min(T, m.end + 1)
        if counts[b, m.joint] - counts[a, m.joint] > 0:
            kept.append(m)
        elif m.end < first_cmd:
            excluded["startup"] += 1
        else:
            excluded["uncommanded"] += 1
    return kept, excluded


def switching_cases(moves: list[Movement]) -> list[SwitchingCase]:
    """Consecutive movements of different joints."""
    return [
        SwitchingCase(a.joint, b.joint, a.end)
        for a, b in itertools.pairwise(moves)
        if a.joint != b.joint
    ]


def fixed_rank(order: tuple[int, ...], current: int, nxt: int) -> int:
    """Presses needed to walk the cyclic ``order`` from ``current`` to ``nxt`` (1-3)."""
    n = len(order)
    return (order.index(nxt) - order.index(current)) % n


def order_rank(order: tuple[int, ...] | np.ndarray, nxt: int) -> int:
    """Rank (1-3) of ``nxt`` in a switching order that lists the current joint last."""
    return list(order).index(nxt) + 1


def cyclic_orders(n_joints: int = 4) -> list[tuple[int, ...]]:
    """The (n-1)! distinct cyclic orders, each written starting at joint 0."""
    return [(0, *p) for p in itertools.permutations(range(1, n_joints))]


def rank_histogram(ranks: list[int] | np.ndarray, n_ranks: int = 3) -> np.ndarray:
    """Counts of rank 1..n_ranks."""
    r = np.asarray(ranks, dtype=np.int64)
    return np.array([int(np.sum(r == k)) for k in range(1, n_ranks + 1)])


def expected_transition_s(
    histogram: np.ndarray, costs_s: tuple[float, ...] = SWITCH_COST_S
) -> float:
    """Mean switching time of a rank histogram: sum_k p_k cost_k. NaN for no cases."""
    h = np.asarray(histogram, dtype=np.float64)
    total = h.sum()
    if total == 0:
        return float("nan")
    return float(np.dot(h, costs_s[: len(h)]) / total)


def total_transition_s(histogram: np.ndarray, costs_s: tuple[float, ...] = SWITCH_COST_S) -> float:
    """Cumulative switching time of a rank histogram, seconds."""
    return float(np.dot(np.asarray(histogram, dtype=np.float64), costs_s[: len(histogram)]))


def best_fixed_order(
    cases: list[SwitchingCase], costs_s: tuple[float, ...] = SWITCH_COST_S, n_joints: int = 4
) -> tuple[tuple[int, ...], np.ndarray]:
    """The cyclic order with the least total switching time on ``cases`` (ties: more cases
    ranked first, then the first order in ``cyclic_orders``); returns (order, histogram)."""
    best: tuple[tuple[float, int, int], tuple[int, ...], np.ndarray] | None = None
    for i, order in enumerate(cyclic_orders(n_joints)):
        h = rank_histogram([fixed_rank(order, c.current, c.next) for c in cases])
        key = (round(total_transition_s(h, costs_s), 9), -int(h[0]), i)
        if best is None or key < best[0]:
            best = (key, order, h)
    assert best is not None
    return best[1], best[2]
