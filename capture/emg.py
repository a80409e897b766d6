"""EMG channel names and the mean absolute value computed at every 50 Hz step."""

from __future__ import annotations

import numpy as np

CHANNELS: tuple[str, ...] = ("emg1_extensor", "emg2_flexor", "emg_switch")
"""Channel names in acquisition order: two proportional channels, then the switch channel."""


def mav(block: np.ndarray) -> np.ndarray:
    """Mean absolute value per channel of a (channels, samples) block -> (channels,) volts."""
    # what ndarray.mean does (a pairwise sum, then one division), without its Python wrapper
    return _sum(np.abs(block), axis=1) / block.shape[1]


_sum = np.add.reduce
