"""True (post-hoc) predictions: the discounted sum of future cumulants (Sec. IV-C)."""

from __future__ import annotations

import numpy as np


def true_returns(cumulants: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_{t+1} + gamma r_{t+2} + ... for (T, G) cumulants, truncated at the trial's end.

    Row t of the cumulants is observed with step t, and the learner's prediction after step
    t (w . x_t) estimates exactly this G_t, so the two line up row for row.
    """
    r = np.asarray(cumulants, dtype=np.float64)
    out = np.zeros_like(r)
    acc = np.zeros(r.shape[1])
    for t in range(r.shape[0] - 2, -1, -1):
        acc = r[t + 1] + gamma * acc
        out[t] = acc
    return out


def mean_abs_normalised_error(
    predictions: np.ndarray, returns: np.ndarray, gamma: float, tail_steps: int | None = None
) -> float:
    """Mean |p_t - G_t| * (1 - gamma) over steps and GVFs.

    The last ``tail_steps`` (default: about five half-lives of gamma) are left out: there the
    truncated return no longer stands for what a learner should predict.
    """
    if tail_steps is None:
        tail_steps = int(round(5 * np.log(0.5) / np.log(gamma)))
    n = max(predictions.shape[0] - tail_steps, 0)
    if n == 0:
        return float("nan")
    return float(np.mean(np.abs(predictions[:n] - returns[:n])) * (1.0 - gamma))
