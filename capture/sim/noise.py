"""Standard normal draws for per-step simulation, fetched in bulk from a generator.

Drawing one small array per call costs more than the physics it perturbs; drawing 4,096 at a
time keeps the stream a deterministic function of the generator while costing one generator
step a draw.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


class NormalStream:
    """Successive standard normal floats from ``rng``: ``take()`` returns the next one."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self.rng = rng
        self.block = block
        # a generator's __next__ is cheaper than a method that keeps an index
        self.take = self._draws().__next__

    def _draws(self) -> Iterator[float]:
        while True:
            yield from self.rng.standard_normal(self.block).tolist()
