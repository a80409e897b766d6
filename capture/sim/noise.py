"""Standard normal draws for per-step simulation, fetched in bulk from a generator.

Drawing one small array per call costs more than the physics it perturbs; drawing 4,096 at a
time keeps the stream a deterministic function of the generator while costing a list lookup.
"""

from __future__ import annotations

import numpy as np


class NormalStream:
    """Successive standard normal floats from ``rng``."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self.rng = rng
        self.block = block
        self._buf: list[float] = []
        self._i = 0

    def take(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal(self.block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v
