"""The 32-signal frame of Table I, built each step from the devices' readings."""

from __future__ import annotations

import numpy as np

from ..schemas import catalogue
from ..schemas.catalogue import ACTIVITY_TRACE_TAU, N_SIGNALS
from . import ax12
from .devices import ServoReading

# Column positions, resolved once.
_POS = [catalogue.signal_index(f"{j}_position") for j in catalogue.JOINTS]
_VEL = [catalogue.signal_index(f"{j}_velocity") for j in catalogue.JOINTS]
_LOAD = [catalogue.signal_index(f"{j}_load") for j in catalogue.JOINTS]
_VOLT = [catalogue.signal_index(f"{j}_voltage") for j in catalogue.JOINTS]
_TEMP = [catalogue.signal_index(f"{j}_temperature") for j in catalogue.JOINTS]
_FORCE = catalogue.signal_index("hand_force")
_MAV_SWITCH = catalogue.signal_index("emg_switch_mav")
_MAV1 = catalogue.signal_index("emg1_mav")
_MAV2 = catalogue.signal_index("emg2_mav")
_CONTROL = [catalogue.signal_index(f"{j}_control_state") for j in catalogue.JOINTS]
_TRACE = [catalogue.signal_index(f"{j}_activity_trace") for j in catalogue.JOINTS]


class FrameBuilder:
    """Keeps the activity traces and turns one step's readings into the raw 32-vector."""

    def __init__(self, tau: float = ACTIVITY_TRACE_TAU) -> None:
        self.tau = tau
        self.traces = np.zeros(4)
        self.last_good: list[ServoReading] | None = None

    def build(
        self,
        servos: list[ServoReading],
        force_v: float,
        mav_v: np.ndarray,
        selected: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """-> (raw signals (32,), joint activity (4,)). ``mav_v`` is (extensor, flexor, switch).

        A servo whose read failed this step contributes its last good reading and no activity.
        """
        raw = np.empty(N_SIGNALS)
        activity = np.zeros(4)
        for j, r in enumerate(servos):
            if not r.ok and self.last_good is not None:
                r = self.last_good[j]
                moving = False
            else:
                moving = r.moving
            raw[_POS[j]] = r.present_position
            raw[_VEL[j]] = ax12.decode_signed(r.present_speed)
            raw[_LOAD[j]] = ax12.decode_signed(r.present_load)
            raw[_VOLT[j]] = r.present_voltage / 10.0
            raw[_TEMP[j]] = r.present_temperature
            activity[j] = 1.0 if moving else 0.0
            raw[_CONTROL[j]] = 1.0 if j == selected else 0.0
        if all(r.ok for r in servos):
            self.last_good = list(servos)
        raw[_FORCE] = force_v
        raw[_MAV1] = mav_v[0]
        raw[_MAV2] = mav_v[1]
        raw[_MAV_SWITCH] = mav_v[2]
        self.traces = (1.0 - self.tau) * self.traces + self.tau * activity
        for j in range(4):
            raw[_TRACE[j]] = self.traces[j]
        return raw, activity
