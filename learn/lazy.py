"""Exact lazy bookkeeping of a shared, decaying trace over binary features.

TD(lambda) with one trace ``e`` shared by G GVFs updates every weight with a nonzero trace at
every step: ``W[i] += c * e[i]`` for a per-GVF coefficient ``c`` (``alpha * delta`` for
TD(lambda)), and decays every trace, ``e[i] <- decay * e[i]``, except the few active ones. A
feature that stays inactive from step ``a`` to step ``b`` therefore receives

    W[i](b) = W[i](a) + e[i](a) * sum_{s=a+1..b} c(s) * decay ** (s - a).

We keep one global *scale* ``D`` (decay to the power of the steps since the current *epoch*
began) and one global *accumulator* ``Z = sum_s c(s) * D(s)`` over the epoch. A feature
stores its weights as last *settled*, its trace divided by the scale (``ehat = e / D``), the
accumulator at that moment (``Zs``) and the epoch number. Reading a feature settles it:
``W += ehat * (Z - Zs)``, exactly the sum above, in a few operations per GVF, so a step costs
O(n_active * G) whatever the number of features.

Epochs keep the arithmetic exact to rounding. When ``D`` falls below ``MIN_SCALE`` (or after
``MAX_EPOCH_STEPS`` steps, which bounds ``Z`` when the decay is 1) the epoch is closed: its
final ``Z`` and ``D`` go into a history and a new epoch starts with ``D = 1, Z = 0``. A
feature last settled in an older epoch is carried through the closed epochs one by one
(``W += e * Zend[q]; e *= Dend[q]``) until it reaches the current epoch or its trace has
underflowed to exactly zero. Each closed epoch shrinks the trace by at least ``MIN_SCALE``,
so this walk is bounded (about 110 epochs for 2**-10) and nothing is ever thresholded. No
step ever visits all features, so no step is slow: there is no global rebase.

Memory layout, for G GVFs:
    table:  (n_features, 2G + 1) float64, row i = [W[i, 0..G-1], Zs[i, 0..G-1], ehat[i]]
            (a feature's weights are contiguous, and one row is all a step touches).
    epoch:  (n_features,) int64, epoch of the last settle.
    frame:  (G + 1,) float64, [D, Z[0..G-1]] of the current epoch.
    hist_z: (capacity, G) float64, final Z of closed epochs; hist_d: (capacity,), final D.
    counters: (4,) int64, [current epoch, steps in the epoch, has previous x, steps seen].
"""

import numba
import numpy as np

MIN_SCALE = 2.0**-10
"""An epoch closes when the scale D falls below this (error grows like 1 / MIN_SCALE)."""

MAX_EPOCH_STEPS = 16384
"""An epoch closes after this many steps even if D has not decayed (decay close to 1)."""

EPOCH = 0
EPOCH_STEPS = 1
HAS_X = 2
N_STEPS = 3
N_COUNTERS = 4

OK = 0
NEED_HISTORY = 1
BAD_OBSERVATION = 2
BAD_CUMULANT = 3


def new_state(n_features: int, n_gvfs: int, history_capacity: int = 64) -> dict:
    """Fresh bookkeeping arrays for zero weights and zero traces (see the module docstring)."""
    frame = np.zeros(n_gvfs + 1)
    frame[0] = 1.0
    return {
        "table": np.zeros((n_features, 2 * n_gvfs + 1)),
        "epoch": np.zeros(n_features, dtype=np.int64),
        "frame": frame,
        "hist_z": np.zeros((history_capacity, n_gvfs)),
        "hist_d": np.zeros(history_capacity),
        "counters": np.zeros(N_COUNTERS, dtype=np.int64),
    }


@numba.njit(cache=True)
def settle(i, table, epoch, frame, counters, hist_z, hist_d):
    """Bring feature ``i`` up to date in the current epoch (its weights become exact)."""
    g = frame.shape[0] - 1
    m = counters[EPOCH]
    ehat = table[i, 2 * g]
    k = epoch[i]
    if k == m:
        if ehat != 0.0:
            for j in range(g):
                table[i, j] += ehat * (frame[1 + j] - table[i, g + j])
    else:
        if ehat != 0.0:
            # rest of the epoch it was last settled in
            for j in range(g):
                table[i, j] += ehat * (hist_z[k, j] - table[i, g + j])
            e = ehat * hist_d[k]
            # whole closed epochs in between, until the trace underflows to zero
            q = k + 1
            while q < m and e != 0.0:
                for j in range(g):
                    table[i, j] += e * hist_z[q, j]
                e *= hist_d[q]
                q += 1
            # the current epoch so far (its scale started at 1, so ehat = e)
            if e != 0.0:
                for j in range(g):
                    table[i, j] += e * frame[1 + j]
            table[i, 2 * g] = e
        epoch[i] = m
    for j in range(g):
        table[i, g + j] = frame[1 + j]


@numba.njit(cache=True)
def settle_sum(indices, out, table, epoch, frame, counters, hist_z, hist_d):
    """Settle every feature of ``indices``; ``out`` (G,) <- the sum of their weights (w . x)."""
    g = out.shape[0]
    out[:] = 0.0
    for n in range(indices.shape[0]):
        i = indices[n]
        settle(i, table, epoch, frame, counters, hist_z, hist_d)
        for j in range(g):
            out[j] += table[i, j]


@numba.njit(cache=True)
def advance(c, decay, frame, counters, hist_z, hist_d):
    """Decay the scale and add ``c * D`` to Z, for every feature at once; close the epoch.

    After this, a feature settled before the call has (implicitly) its trace decayed once and
    its weights increased by ``c * e``. Returns the scale before the call.
    """
    g = c.shape[0]
    scale_before = frame[0]
    scale = scale_before * decay
    for j in range(g):
        frame[1 + j] += c[j] * scale
    counters[EPOCH_STEPS] += 1
    if scale < MIN_SCALE or counters[EPOCH_STEPS] >= MAX_EPOCH_STEPS:
        m = counters[EPOCH]
        for j in range(g):
            hist_z[m, j] = frame[1 + j]
            frame[1 + j] = 0.0
        hist_d[m] = scale
        frame[0] = 1.0
        counters[EPOCH] = m + 1
        counters[EPOCH_STEPS] = 0
    else:
        frame[0] = scale
    return scale_before


@numba.njit(cache=True)
def write_active(i, e_new, delta_w, table, epoch, frame, counters):
    """Store feature ``i`` (settled before the last :func:`advance`) explicitly updated.

    Its weights get ``delta_w`` (G,) and its trace becomes ``e_new``; it is then recorded in
    the current epoch, so the implicit update of :func:`advance` does not apply to it.
    """
    g = delta_w.shape[0]
    for j in range(g):
        table[i, j] += delta_w[j]
        table[i, g + j] = frame[1 + j]
    table[i, 2 * g] = e_new / frame[0]
    epoch[i] = counters[EPOCH]


@numba.njit(cache=True)
def settled_values(table, epoch, frame, counters, hist_z, hist_d):
    """Exact weights (n_features, G) and traces (n_features,) of every feature, read only."""
    n = table.shape[0]
    g = frame.shape[0] - 1
    weights = np.empty((n, g))
    traces = np.empty(n)
    row = np.empty((1, table.shape[1]))
    one = np.zeros(1, dtype=np.int64)
    for i in range(n):
        row[0, :] = table[i, :]
        one[0] = epoch[i]
        settle(0, row, one, frame, counters, hist_z, hist_d)
        weights[i, :] = row[0, :g]
        traces[i] = row[0, 2 * g] * frame[0]
    return weights, traces
