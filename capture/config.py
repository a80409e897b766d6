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

SWITCHING_MODES = ("fixed", "adaptive", "autonomous")

DEFAULT_EPOCH_NS = 1_341_100_800_000_000_000  # 2012-07-01T00:00:00Z, the simulated rig's clock


@dataclass(frozen=True)
class AutonomousConfig:
    """Autonomous switching (Edwards et al. 2016): when a movement ends and the leading
    normalised prediction p_j (1 - gamma) of another joint stays at or above ``threshold``
    for ``dwell_s`` seconds of rig time, with no press and no movement meanwhile, the arm
    selects that joint itself. The user's presses override it: a press during the dwell
    cancels it, and presses after it walk the list on from the joint it selected."""

    threshold: float = 0.15  # of the normalised prediction, which lies in [0, 1]
    dwell_s: float = 0.2  # rig time the same joint must lead above the threshold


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
    switching: str = "fixed"  # "fixed", "adaptive" or "autonomous"
    order: tuple[str, ...] = EXPERT_ORDER
    realtime: bool = False
    flush_interval_s: float = 1.0  # finished chunks reach the file at least this often
    fsync_interval_s: float = 1.0  # wall time between fsyncs at most (0: at every flush)
    control: ControlConfig = field(default_factory=ControlConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    autonomous: AutonomousConfig = field(default_factory=AutonomousConfig)

    def __post_init__(self) -> None:
        if sorted(self.order) != sorted(JOINTS):
            raise ValueError("a switching order names each joint exactly once")
        if self.switching not in SWITCHING_MODES:
            raise ValueError("switching is 'fixed', 'adaptive' or 'autonomous'")
        a = self.autonomous
        if not (0.0 <= a.threshold <= 1.0) or not (0.0 <= a.dwell_s <= 60.0):
            raise ValueError("autonomous threshold lies in [0, 1] and dwell in [0, 60] s")

    @property
    def start_ns(self) -> int:
        """Log time of this trial's first step."""
        return self.epoch_ns + int(round((self.trial - 1) * self.trial_spacing_s * 1e9))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if self.switching != "autonomous":
            # settings that act only in autonomous mode are not stored otherwise, so the
            # recordings of the other modes keep the bytes they had before the mode existed
            del d["autonomous"]
            d["sim"]["user"].pop("auto_reaction_s")
        if not self.sim.user.order_blind:
            d["sim"]["user"].pop("order_blind")
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)
