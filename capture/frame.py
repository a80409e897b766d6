"""The 32-signal frame of Table I, built each step from the devices' readings.

One compiled kernel turns a step's servo registers (an (n, 12) int64 array, the fields of
:class:`~dynswitch.capture.devices.interfaces.ServoReading` in order), the force and the
MAVs into the raw frame, its normalised values, the joints' activity and whether any raw value lies
outside its range (``tests/reference/frame.py`` keeps the same steps written out in Python,
and the tests hold the two to the same values).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import numpy as np
from numba import njit

from ..schemas import catalogue
from ..schemas.catalogue import ACTIVITY_TRACE_TAU, N_SIGNALS
from .devices.interfaces import ServoReading

# Column positions, resolved once (tuples: constants of the compiled kernel).
_POS = tuple(catalogue.signal_index(f"{j}_position") for j in catalogue.JOINTS)
_VEL = tuple(catalogue.signal_index(f"{j}_velocity") for j in catalogue.JOINTS)
_LOAD = tuple(catalogue.signal_index(f"{j}_load") for j in catalogue.JOINTS)
_VOLT = tuple(catalogue.signal_index(f"{j}_voltage") for j in catalogue.JOINTS)
_TEMP = tuple(catalogue.signal_index(f"{j}_temperature") for j in catalogue.JOINTS)
_FORCE = catalogue.signal_index("hand_force")
_MAV_SWITCH = catalogue.signal_index("emg_switch_mav")
_MAV1 = catalogue.signal_index("emg1_mav")
_MAV2 = catalogue.signal_index("emg2_mav")
_CONTROL = tuple(catalogue.signal_index(f"{j}_control_state") for j in catalogue.JOINTS)
_TRACE = tuple(catalogue.signal_index(f"{j}_activity_trace") for j in catalogue.JOINTS)
_N_JOINTS = len(catalogue.JOINTS)
# the columns above as one array (a constant of the kernel; indexing it compiles faster
# than indexing tuples): position, velocity, load, voltage, temperature, control, trace
_COLUMNS = np.array([_POS, _VEL, _LOAD, _VOLT, _TEMP, _CONTROL, _TRACE], dtype=np.int64)
_LOW = np.array([s.low for s in catalogue.SIGNALS])
_HIGH = np.array([s.high for s in catalogue.SIGNALS])
_SPAN = np.array([s.high - s.low for s in catalogue.SIGNALS])
# ServoReading fields, by position
_F_POS, _F_SPEED, _F_LOAD, _F_VOLT, _F_TEMP, _F_MOVING, _F_OK = 1, 2, 3, 4, 5, 6, 11

_FRAME_SIGNATURE = (
    "void(int64[:, ::1], int64[:, ::1], float64, float64[::1], int64, float64[::1], float64,"
    " float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1],"
    " int64[::1])"
)


def _frame(rows, last, force_v, mav_v, selected, traces, tau, low, high, span, raw, norm, act,
           flags):  # fmt: skip  # noqa: ANN001, ANN202
    """One step's frame into ``raw``, ``norm`` and ``act``; ``traces`` and ``last`` (the last
    readings all of which were good; ``flags[0]`` says there are some) are updated;
    ``flags[1]`` is 1 when a raw value lies outside [low, high]. A servo whose read failed
    contributes its last good reading and no activity."""
    n = min(rows.shape[0], _N_JOINTS)
    has_last = flags[0] != 0
    all_ok = True
    for i in range(raw.shape[0]):
        raw[i] = 0.0
    for j in range(n):
        src = rows
        moving = rows[j, _F_MOVING] != 0
        if rows[j, _F_OK] == 0:
            all_ok = False
            if has_last:
                src = last
                moving = False
        speed, load = src[j, _F_SPEED], src[j, _F_LOAD]  # ax12.decode_signed
        raw[_COLUMNS[0, j]] = src[j, _F_POS]
        raw[_COLUMNS[1, j]] = -(speed & 0x3FF) if speed & 1024 else speed & 0x3FF
        raw[_COLUMNS[2, j]] = -(load & 0x3FF) if load & 1024 else load & 0x3FF
        raw[_COLUMNS[3, j]] = src[j, _F_VOLT] / 10.0
        raw[_COLUMNS[4, j]] = src[j, _F_TEMP]
        act[j] = 1.0 if moving else 0.0
        raw[_COLUMNS[5, j]] = 1.0 if j == selected else 0.0
    if all_ok:
        for j in range(rows.shape[0]):
            for k in range(rows.shape[1]):
                last[j, k] = rows[j, k]
        flags[0] = 1
    raw[_FORCE] = force_v
    raw[_MAV1] = mav_v[0]
    raw[_MAV2] = mav_v[1]
    raw[_MAV_SWITCH] = mav_v[2]
    keep = 1.0 - tau
    for j in range(_N_JOINTS):
        traces[j] = keep * traces[j] + tau * act[j]
        raw[_COLUMNS[6, j]] = traces[j]
    clipped = 0
    for i in range(raw.shape[0]):
        v = raw[i]
        if v < low[i] or v > high[i]:
            clipped = 1
        x = (v - low[i]) / span[i]  # catalogue.normalise: NaN stays NaN
        norm[i] = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
    flags[1] = clipped


@functools.cache
def _frame_kernel() -> Callable[..., None]:
    """:func:`_frame` compiled (or loaded from numba's cache) at its first use."""
    return njit(_FRAME_SIGNATURE, cache=True)(_frame)


class FrameBuilder:
    """Keeps the activity traces and turns one step's readings into the raw 32-vector."""

    def __init__(self, tau: float = ACTIVITY_TRACE_TAU) -> None:
        self.tau = tau
        self._traces = np.zeros(_N_JOINTS)
        self._last = np.zeros((_N_JOINTS, len(ServoReading._fields)), dtype=np.int64)
        self._flags = np.zeros(2, dtype=np.int64)
        self._kernel = _frame_kernel()

    @property
    def traces(self) -> np.ndarray:
        """The four joints' activity traces, (4,)."""
        return self._traces.copy()

    def build(
        self,
        servos: Sequence[ServoReading],
        force_v: float,
        mav_v: np.ndarray,
        selected: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """-> (raw signals (32,), joint activity (4,)). ``mav_v`` is (extensor, flexor, switch).

        A servo whose read failed this step contributes its last good reading and no activity.
        """
        raw, _, activity, _ = self.build_all(servos, force_v, mav_v, selected)
        return raw, activity

    def build_all(
        self,
        servos: Sequence[ServoReading],
        force_v: float,
        mav_v: np.ndarray,
        selected: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """-> (raw (32,), normalised (32,) as ``catalogue.normalise`` gives, activity (4,),
        whether a raw value lies outside its signal's range), as :meth:`build`."""
        rows = getattr(servos, "rows", None)  # a bus may hand its registers over as an array
        if rows is None:
            rows = np.array(servos, dtype=np.int64).reshape(len(servos), -1)
        if type(mav_v) is not np.ndarray or mav_v.dtype != np.float64:  # noqa: E721
            mav_v = np.ascontiguousarray(mav_v, dtype=np.float64)
        raw = np.empty(N_SIGNALS)
        norm = np.empty(N_SIGNALS)
        activity = np.zeros(_N_JOINTS)
        flags = self._flags
        try:
            self._kernel(
                rows, self._last, float(force_v), mav_v, int(selected), self._traces, self.tau,
                _LOW, _HIGH, _SPAN, raw, norm, activity, flags,
            )  # fmt: skip
        except TypeError:  # a strided MAV array (the kernel checks before it runs)
            self._kernel(
                rows, self._last, float(force_v), np.ascontiguousarray(mav_v), int(selected),
                self._traces, self.tau, _LOW, _HIGH, _SPAN, raw, norm, activity, flags,
            )  # fmt: skip
        return raw, norm, activity, bool(flags[1])
