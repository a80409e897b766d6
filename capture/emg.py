"""EMG channel names and the mean absolute value computed at every 50 Hz step."""

from __future__ import annotations

import numpy as np
from numba import njit

CHANNELS: tuple[str, ...] = ("emg1_extensor", "emg2_flexor", "emg_switch")
"""Channel names in acquisition order: two proportional channels, then the switch channel."""

_PAIRWISE_MIN, _PAIRWISE_MAX = 8, 128  # block lengths numpy sums in one pass of 8 partial sums


def mav(block: np.ndarray) -> np.ndarray:
    """Mean absolute value per channel of a (channels, samples) block -> (channels,) volts."""
    n = block.shape[-1]
    if (
        block.dtype == np.float64
        and block.ndim == 2
        and _PAIRWISE_MIN <= n <= _PAIRWISE_MAX
        and block.flags.c_contiguous
    ):
        out = np.empty(block.shape[0])
        mav_into(block, out)
        return out
    # what ndarray.mean does (a pairwise sum, then one division), without its Python wrapper
    return _sum(np.abs(block), axis=1) / block.shape[1]


_sum = np.add.reduce


def _mav(block, out):  # noqa: ANN001, ANN202
    """``mav`` of a float64 block of 8 to 128 samples a channel, value for value: numpy's
    add.reduce of a row that long starts from 0 and adds the row's pairwise sum (eight
    partial sums over strides of 8, combined as a tree, then the remainder in order); the
    mean is that over n. No reassociation, no fused multiply-add."""
    n = block.shape[1]
    tail = n - n % 8
    for c in range(block.shape[0]):
        r0 = abs(block[c, 0])
        r1 = abs(block[c, 1])
        r2 = abs(block[c, 2])
        r3 = abs(block[c, 3])
        r4 = abs(block[c, 4])
        r5 = abs(block[c, 5])
        r6 = abs(block[c, 6])
        r7 = abs(block[c, 7])
        for i in range(8, tail, 8):
            r0 += abs(block[c, i])
            r1 += abs(block[c, i + 1])
            r2 += abs(block[c, i + 2])
            r3 += abs(block[c, i + 3])
            r4 += abs(block[c, i + 4])
            r5 += abs(block[c, i + 5])
            r6 += abs(block[c, i + 6])
            r7 += abs(block[c, i + 7])
        s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        for i in range(tail, n):
            s += abs(block[c, i])
        out[c] = (0.0 + s) / n


mav_into = njit(cache=True)(_mav)
""":func:`_mav` compiled at its first call (or loaded from numba's cache): ``mav_into(block,
out)`` for a C-ordered float64 block of 8 to 128 samples a channel. The simulated EMG's
kernel, which makes a block and its MAV at once, calls it too, so it is compiled once."""
