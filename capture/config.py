"""Configuration of a recording session: frozen dataclasses with the paper's defaults.

The whole configuration is serialised to JSON into every recording's metadata, so a file
always says what produced it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from ..schemas.catalogue import EXPERT_ORDER, JOINTS
from .control import ControlConfig
from .sim.world import SimConfig

DEFAULT_EPOCH_NS = 1_341_100_800_000_000_000  # 2012-07-01T00:00:00Z, the simulated rig's clock


@dataclass(frozen=True)
class RecordConfig:
    """One trial: rig, identity, timing, switching and the controller and simulator settings."""

    rig: str = "sim"
    seed: int = 0
    trial: int = 1
    subject: str = "sim-subject"
    session: str = "sim-session"
    epoch_ns: int = DEFAULT_EPOCH_NS  # the simulated rig's clock at the first trial's start
    trial_spacing_s: float = 600.0  # simulated trials start this far apart
    duration_s: float | None = None  # end the trial after this much rig time
    max_duration_s: float = 400.0  # a trial never runs longer than this
    tail_s: float = 1.0  # rig time recorded after the last ball
    switching: str = "fixed"  # "fixed" or "adaptive"
    order: tuple[str, ...] = EXPERT_ORDER
    realtime: bool = False
    flush_interval_s: float = 1.0  # finished chunks reach the file at least this often
    fsync_interval_s: float = 1.0  # wall time between fsyncs at most (0: at every flush)
    control: ControlConfig = field(default_factory=ControlConfig)
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        if sorted(self.order) != sorted(JOINTS):
            raise ValueError("a switching order names each joint exactly once")
        if self.switching not in ("fixed", "adaptive"):
            raise ValueError("switching is 'fixed' or 'adaptive'")

    @property
    def start_ns(self) -> int:
        """Log time of this trial's first step."""
        return self.epoch_ns + int(round((self.trial - 1) * self.trial_spacing_s * 1e9))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)
