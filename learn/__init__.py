"""Online learning of general value functions for dynamic switching (Pilarski et al. 2012).

Pure computation (numpy and numba): a tile coder, a Horde of GVFs learned with exact lazy
TD(lambda) or true online TD(lambda), the dynamic switching order, and learner state files.
"""

from dynswitch.learn.config import LearnerConfig
from dynswitch.learn.errors import LearnError
from dynswitch.learn.horde import Horde, normalised
from dynswitch.learn.order import NO_JOINT, switching_order, switching_orders
from dynswitch.learn.tiles import TileCoder, TileCoderConfig


def make_learner(config: LearnerConfig | None = None) -> Horde:
    """A fresh :class:`Horde` for ``config`` (the paper's configuration by default)."""
    return Horde(config)


__all__ = [
    "Horde",
    "LearnError",
    "LearnerConfig",
    "NO_JOINT",
    "TileCoder",
    "TileCoderConfig",
    "make_learner",
    "normalised",
    "switching_order",
    "switching_orders",
]
