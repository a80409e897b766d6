"""Context-only predictors of the next joint, the baselines every evaluation reports.

Each is learned from the switching cases of a fold's training trials only and ranks the three
joints other than the current one at each test case's decision point:

- ``baseline_current_joint``: how often each joint followed the current joint;
- ``baseline_current_held``: the same, in the context (current joint, ball held), held being
  the raw fingertip force ``hand_force`` above 0.05 V at the decision step;
- ``baseline_previous_current``: in the context (previous joint, current joint), the previous
  joint being the current joint of the trial's preceding switching case (a context of its own,
  "none", for a trial's first case);
- ``baseline_knn``: the votes of the k = 5 training cases nearest (Euclidean) in the 32
  normalised signals at the decision point, each voting for the joint it moved next.

Ties and unseen contexts are settled lexicographically, deterministically: a joint's key is
(its count in the fine context, its count after the current joint alone, its preference
under the expert order walked from the current joint). An unseen fine context has all counts
zero and so falls back to the current-joint table; a current joint never seen in training
falls back to the expert order. Among neighbours at equal distance the earlier training case
(trial order, then time) is taken.

Pure numpy; the neighbour search is one (n_test, n_train) distance matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schemas.catalogue import EXPERT_ORDER, JOINTS, SIGNAL_NAMES
from . import switching as sw

BASELINES: tuple[str, ...] = (
    "baseline_current_joint",
    "baseline_current_held",
    "baseline_previous_current",
    "baseline_knn",
)
HELD_THRESHOLD_V = 0.05  # raw hand_force above this: a ball is held
HAND_FORCE = SIGNAL_NAMES.index("hand_force")
KNN_K = 5
N_JOINTS = len(JOINTS)
NO_PREVIOUS = -1

_EXPERT = tuple(JOINTS.index(j) for j in EXPERT_ORDER)
# _EXPERT_PREFERENCE[cur, j]: 3 for the joint one press from cur under the expert order,
# 2 for two presses, 1 for three, 0 for cur itself
_EXPERT_PREFERENCE = np.array(
    [
        [0 if j == c else N_JOINTS - sw.fixed_rank(_EXPERT, c, j) for j in range(N_JOINTS)]
        for c in range(N_JOINTS)
    ],
    dtype=np.int64,
)


@dataclass(frozen=True)
class CaseContexts:
    """What the baselines may see of n switching cases (and, for training, the answer)."""

    current: np.ndarray  # (n,) int64 joint index of the movement that ended
    next: np.ndarray  # (n,) int64 joint moved next
    held: np.ndarray  # (n,) bool, ball held at the decision step
    previous: np.ndarray  # (n,) int64 joint of the movement before, NO_PREVIOUS for none
    signals: np.ndarray  # (n, 32) float64 normalised signals at the decision step

    def __len__(self) -> int:
        return int(self.current.shape[0])


def contexts(raw: np.ndarray, signals: np.ndarray, cases: list[sw.SwitchingCase]) -> CaseContexts:
    """The contexts of one trial's ``cases`` from its raw (T, 32) and normalised (T, 32)
    signals, in case order."""
    n = len(cases)
    steps = np.array([c.decision for c in cases], dtype=np.int64)
    current = np.array([c.current for c in cases], dtype=np.int64)
    previous = np.full(n, NO_PREVIOUS, dtype=np.int64)
    previous[1:] = current[:-1]
    return CaseContexts(
        current=current,
        next=np.array([c.next for c in cases], dtype=np.int64),
        held=np.asarray(raw, dtype=np.float64)[steps, HAND_FORCE] > HELD_THRESHOLD_V
        if n
        else np.zeros(0, dtype=bool),
        previous=previous,
        signals=np.ascontiguousarray(np.asarray(signals, dtype=np.float64)[steps])
        if n
        else np.zeros((0, np.asarray(signals).shape[1])),
    )


def concat(parts: list[CaseContexts]) -> CaseContexts:
    """The cases of several trials, in the order given."""
    if not parts:
        return CaseContexts(
            *(np.zeros(0, dtype=np.int64) for _ in range(2)),
            np.zeros(0, dtype=bool),
            np.zeros(0, dtype=np.int64),
            np.zeros((0, len(SIGNAL_NAMES))),
        )
    return CaseContexts(
        current=np.concatenate([p.current for p in parts]),
        next=np.concatenate([p.next for p in parts]),
        held=np.concatenate([p.held for p in parts]),
        previous=np.concatenate([p.previous for p in parts]),
        signals=np.concatenate([p.signals for p in parts]),
    )


def _counts(context: np.ndarray, n_contexts: int, nxt: np.ndarray) -> np.ndarray:
    """(n_contexts, 4) table: how often each joint came next in each context."""
    flat = context * N_JOINTS + nxt
    return np.bincount(flat, minlength=n_contexts * N_JOINTS).reshape(n_contexts, N_JOINTS)


def rank_orders(keys: list[np.ndarray], current: np.ndarray) -> np.ndarray:
    """(n, 3) switching orders, the joints other than ``current`` ranked by the keys
    (each (n, 4) non-negative ints, compared lexicographically), then by the expert order."""
    n = current.shape[0]
    total = np.zeros((n, N_JOINTS), dtype=np.int64)
    for k in keys:
        k = np.asarray(k, dtype=np.int64)
        base = int(k.max()) + 1 if k.size else 1
        total = total * base + k  # lexicographic as one integer; counts are small
    total = total * N_JOINTS + _EXPERT_PREFERENCE[current]
    total[np.arange(n), current] = -1  # the current joint is listed last, never offered
    return np.argsort(-total, axis=1, kind="stable")[:, : N_JOINTS - 1]


def order_ranks(orders: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """(n,) rank 1-3 of each case's next joint in its (n, 3) order."""
    hit = orders == np.asarray(nxt)[:, None]
    if not bool(hit.any(axis=1).all()):
        raise ValueError("a case's next joint is not among the joints its order offers")
    return np.argmax(hit, axis=1) + 1


def knn_votes(train: CaseContexts, test: CaseContexts, k: int = KNN_K) -> np.ndarray:
    """(n_test, 4) votes: how many of each test case's k nearest training cases moved each
    joint next (Euclidean distance on the normalised signals; ties to the earlier case)."""
    n_test = len(test)
    votes = np.zeros((n_test, N_JOINTS), dtype=np.int64)
    if len(train) == 0 or n_test == 0:
        return votes
    diff = test.signals[:, None, :] - train.signals[None, :, :]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    k = min(k, len(train))
    nearest = np.argsort(d2, axis=1, kind="stable")[:, :k]
    np.add.at(votes, (np.repeat(np.arange(n_test), k), train.next[nearest].ravel()), 1)
    return votes


def predict(train: CaseContexts, test: CaseContexts, k: int = KNN_K) -> dict[str, np.ndarray]:
    """Fit every baseline on ``train`` and give its (n_test, 3) order for each test case."""
    cur = test.current
    by_current = _counts(train.current, N_JOINTS, train.next)[cur]
    held = _counts(train.current * 2 + train.held, 2 * N_JOINTS, train.next)
    prev = _counts(
        (train.previous + 1) * N_JOINTS + train.current, (N_JOINTS + 1) * N_JOINTS, train.next
    )
    return {
        "baseline_current_joint": rank_orders([by_current], cur),
        "baseline_current_held": rank_orders(
            [held[cur * 2 + test.held.astype(np.int64)], by_current], cur
        ),
        "baseline_previous_current": rank_orders(
            [prev[(test.previous + 1) * N_JOINTS + cur], by_current], cur
        ),
        "baseline_knn": rank_orders([knn_votes(train, test, k), by_current], cur),
    }


def ranks(train: CaseContexts, test: CaseContexts, k: int = KNN_K) -> dict[str, np.ndarray]:
    """Every baseline's (n_test,) rank of the joint each test case moved next."""
    return {name: order_ranks(o, test.next) for name, o in predict(train, test, k).items()}
