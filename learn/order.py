"""Dynamic switching order: which joint to offer first, second, ... at the next switch.

Joints (indexed 0 = shoulder, 1 = elbow, 2 = wrist, 3 = hand) are ranked by the magnitude of
their predictions, largest first; the currently selected joint goes last (switching to it is
pointless); equal magnitudes keep the lower joint index first.
"""

from __future__ import annotations

import numpy as np

from dynswitch.learn.errors import LearnError

NO_JOINT = -1
"""A ``selected`` value meaning no joint is selected: every joint is ranked by magnitude."""


def switching_orders(predictions: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """Switching order at every step of a trial.

    Args:
        predictions: (T, J) predictions (any scale; only magnitudes matter), J = 4 joints.
        selected: (T,) int index of the selected joint at each step, or NO_JOINT.

    Returns:
        (T, J) int64: row t lists the joints, the one to offer first in column 0.

    Raises:
        LearnError: wrong shapes, NaN predictions, or a selected joint out of range.
    """
    P = np.asarray(predictions, dtype=np.float64)
    sel = np.asarray(selected)
    if P.ndim != 2 or sel.shape != (P.shape[0],):
        raise LearnError(
            f"predictions must be (T, J) and selected (T,), got {P.shape} and {sel.shape}"
        )
    if sel.size and not np.issubdtype(sel.dtype, np.integer):
        raise LearnError(f"selected joints must be integers, got {sel.dtype}")
    if np.isnan(P).any():
        raise LearnError("predictions hold NaN")
    n_joints = P.shape[1]
    if sel.size and (sel.min() < NO_JOINT or sel.max() >= n_joints):
        raise LearnError(f"selected joints must lie in [0, {n_joints}) or be {NO_JOINT}")
    key = -np.abs(P)
    rows = np.flatnonzero(sel != NO_JOINT)
    # magnitudes are >= 0, so a key of +inf sorts the selected joint after all others
    key[rows, sel[rows]] = np.inf
    return np.argsort(key, axis=1, kind="stable").astype(np.int64)


def switching_order(predictions: np.ndarray, selected: int) -> tuple[int, ...]:
    """Switching order for one step.

    Args:
        predictions: (J,) predictions, one per joint.
        selected: index of the selected joint, or NO_JOINT.

    Returns:
        The J joint indices, the one to offer first first.
    """
    p = np.asarray(predictions, dtype=np.float64)
    if p.ndim != 1:
        raise LearnError(f"predictions must be (J,), got {p.shape}")
    order = switching_orders(p[None, :], np.array([selected], dtype=np.int64))
    return tuple(int(j) for j in order[0])
