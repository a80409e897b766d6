"""Bootstrap confidence over trials for the switching metric of Sec. V.

Switching cases of one trial are not independent (one user, one arm, one run of balls), so
the unit resampled is the test trial: each of B resamples draws as many test trials as there
are, with replacement, and pools their cases. For every row (an order: learned, fixed, a
baseline) that gives B values of the ranked-first share and of the expected transition time
E[T] = sum_k p_k cost_k; the 95% interval is their 2.5th and 97.5th percentiles. Differences
between two rows are taken within each resample (paired: the same trials, the same cases).

The resamples come from one seeded generator, so the same inputs give the same intervals.
"""

from __future__ import annotations

import numpy as np

DEFAULT_RESAMPLES = 2000
N_RANKS = 3


def trial_histograms(ranks: np.ndarray, trial: np.ndarray, n_trials: int) -> np.ndarray:
    """(n_trials, 3) counts of ranks 1-3 per trial, from per-case ranks and trial indices."""
    r = np.asarray(ranks, dtype=np.int64)
    t = np.asarray(trial, dtype=np.int64)
    if r.shape != t.shape:
        raise ValueError("one trial index per rank")
    flat = t * N_RANKS + (r - 1)
    return np.bincount(flat, minlength=n_trials * N_RANKS).reshape(n_trials, N_RANKS)


def resample_weights(n_trials: int, resamples: int, seed: int) -> np.ndarray:
    """(resamples, n_trials) how many times each trial is drawn in each resample."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_trials, size=(resamples, n_trials))
    flat = (np.arange(resamples)[:, None] * n_trials + idx).ravel()
    return np.bincount(flat, minlength=resamples * n_trials).reshape(resamples, n_trials)


def statistics(histograms: np.ndarray, costs_s: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """Ranked-first share (%) and E[T] (s) of (..., 3) rank histograms; NaN where empty."""
    h = np.asarray(histograms, dtype=np.float64)
    n = h.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        first = np.where(n > 0, 100.0 * h[..., 0] / n, np.nan)
        expected = np.where(n > 0, h @ np.asarray(costs_s[:N_RANKS], dtype=np.float64) / n, np.nan)
    return first, expected


def interval(values: np.ndarray) -> list[float] | None:
    """The central 95% of ``values`` (NaN left out), [low, high], or None if none."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    lo, hi = np.percentile(v, [2.5, 97.5])
    return [round(float(lo), 6), round(float(hi), 6)]


def bootstrap(
    by_trial: dict[str, np.ndarray],
    costs_s: tuple[float, ...],
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
) -> dict[str, dict[str, np.ndarray]]:
    """Resampled statistics of every row from its (n_trials, 3) per-trial histograms.

    Returns, per row, ``first_rank_pct`` and ``expected_transition_s``: (resamples,) arrays,
    every row drawn on the same resampled trials.
    """
    n_trials = next(iter(by_trial.values())).shape[0] if by_trial else 0
    if n_trials == 0:
        return {
            k: {"first_rank_pct": np.zeros(0), "expected_transition_s": np.zeros(0)}
            for k in by_trial
        }
    w = resample_weights(n_trials, resamples, seed).astype(np.float64)
    out = {}
    for name, h in by_trial.items():
        first, expected = statistics(w @ np.asarray(h, dtype=np.float64), costs_s)
        out[name] = {"first_rank_pct": first, "expected_transition_s": expected}
    return out
