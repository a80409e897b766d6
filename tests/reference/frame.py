"""The 32-signal frame of Table I written out in Python, one servo at a time: the reference
the compiled frame kernel of ``capture/frame.py`` is held to
(``tests/capture/sim/test_kernels.py``).
"""

from __future__ import annotations

import numpy as np

from dynswitch.capture.devices.interfaces import ServoReading
from dynswitch.schemas import catalogue
from dynswitch.schemas.catalogue import ACTIVITY_TRACE_TAU, N_SIGNALS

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


class ReferenceFrameBuilder:
    """Keeps the activity traces and turns one step's readings into the raw 32-vector."""

    def __init__(self, tau: float = ACTIVITY_TRACE_TAU) -> None:
        self.tau = tau
        self._traces = [0.0, 0.0, 0.0, 0.0]
        self.last_good: list[ServoReading] | None = None

    @property
    def traces(self) -> np.ndarray:
        """The four joints' activity traces, (4,)."""
        return np.array(self._traces)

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
        # filled as a list and converted once: 32 numpy item assignments cost more
        raw = [0.0] * N_SIGNALS
        activity = [0.0, 0.0, 0.0, 0.0]
        last = self.last_good
        all_ok = True
        for j, r in enumerate(servos):
            if not r.ok:
                all_ok = False
                if last is not None:
                    r = last[j]
                    moving = False
                else:
                    moving = r.moving
            else:
                moving = r.moving
            raw[_POS[j]] = r.present_position
            speed, load = r.present_speed, r.present_load  # ax12.decode_signed, inline
            raw[_VEL[j]] = -(speed & 0x3FF) if speed & 1024 else speed & 0x3FF
            raw[_LOAD[j]] = -(load & 0x3FF) if load & 1024 else load & 0x3FF
            raw[_VOLT[j]] = r.present_voltage / 10.0
            raw[_TEMP[j]] = r.present_temperature
            activity[j] = 1.0 if moving else 0.0
            raw[_CONTROL[j]] = 1.0 if j == selected else 0.0
        if all_ok:
            self.last_good = list(servos)
        raw[_FORCE] = force_v
        m = mav_v.tolist() if isinstance(mav_v, np.ndarray) else list(mav_v)
        raw[_MAV1] = m[0]
        raw[_MAV2] = m[1]
        raw[_MAV_SWITCH] = m[2]
        keep, tau = 1.0 - self.tau, self.tau
        traces = self._traces
        for j in range(4):
            raw[_TRACE[j]] = traces[j] = keep * traces[j] + tau * activity[j]
        return np.array(raw, dtype=np.float64), np.array(activity)
