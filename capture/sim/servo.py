"""Simulated AX-12 servo physics, at the level of the servo's own control table.

Each :class:`SimServo` holds the registers a real AX-12 exposes (goal position, moving speed,
present position / speed / load / voltage / temperature, moving) and advances them in time:
the servo moves toward its goal at its moving speed with a first-order velocity lag, stops at
its angle limits or at an obstacle, feels gravity and grip load, heats slowly under load and
reads back with sensor noise and register quantisation. The simulated rig and the Protocol 1.0
bus emulator both drive these objects, so the bus driver can be tested against the same
physics the rig simulation uses.

The state of a set of servos lives in the arrays of one :class:`ServoBank` (a servo made on
its own has a bank of one); the physics and the register reads are compiled kernels over
the bank, so the simulated rig steps and reads its four servos in one call each, and a
:class:`SimServo` is a view of one row (``tests/reference/servo.py`` keeps the same physics
written out in Python, one servo at a time, and the tests hold the two to the same values).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ...schemas import ax12

POS_UNITS_PER_SPEED_UNIT = ax12.RPM_PER_SPEED_UNIT * 6.0 / ax12.DEG_PER_UNIT  # (units/s) / unit
_MAX_SPEED = ax12.MAX_SPEED_UNITS
_RAD_PER_UNIT = ax12.RAD_PER_UNIT
_DIRECTION_BIT = ax12.DIRECTION_BIT
NOISE_BLOCK = 4096  # standard normals drawn from the generator at a time, per servo


@dataclass(frozen=True)
class ServoParams:
    """Physical parameters of one servo on the arm (units noted per field)."""

    servo_id: int
    cw_limit: int  # position units
    ccw_limit: int  # position units
    lag_s: float = 0.05  # velocity time constant
    gravity_load: float = 0.0  # load units at horizontal, scaled by cos(angle)
    gravity_zero: int = 512  # position at which the link is horizontal
    payload_load: float = 0.0  # extra gravity load units while a ball is held
    friction_load: float = 20.0  # load units at 100 speed units
    heat_c_per_s: float = 0.9  # heating at full load
    cool_per_s: float = 0.004  # Newtonian cooling rate toward ambient
    position_noise: float = 0.6  # position units (std)
    speed_noise: float = 1.5  # speed units (std)
    load_noise: float = 4.0  # load units (std)
    compliance_margin: int = 1  # registers 26/27: no drive within this many units of goal


# columns of a bank's float state, integer state and parameters
POSITION, VELOCITY, LOAD, TEMPERATURE, VOLTAGE, EXTRA_LOAD, BLOCK_ABOVE, BLOCK_BELOW = range(8)
GOAL, SPEED, TORQUE_ENABLED, CW_LIMIT, CCW_LIMIT, TORQUE_LIMIT, PAYLOAD = range(7)
_PARAMS = ("lag_s", "gravity_load", "gravity_zero", "payload_load", "friction_load",
           "heat_c_per_s", "cool_per_s", "position_noise", "speed_noise", "load_noise",
           "compliance_margin")  # fmt: skip
(_LAG, _GRAVITY, _GRAVITY_ZERO, _PAYLOAD_LOAD, _FRICTION, _HEAT, _COOL, _POS_NOISE,
 _SPEED_NOISE, _LOAD_NOISE, _MARGIN) = range(len(_PARAMS))  # fmt: skip


def _step(f, r, p, dt_s, ambient_c, supply_v, lo, hi):  # noqa: ANN001, ANN202
    """Advance servos ``lo .. hi-1`` by ``dt_s``; a ``supply_v`` that is not NaN is their
    voltage first. A NaN obstacle is none. Every operation is the one of
    ``tests/reference/servo.py``, in its order (no reassociation, no fused multiply-add)."""
    for j in range(lo, hi):
        if not math.isnan(supply_v):
            f[j, VOLTAGE] = supply_v
        position = f[j, POSITION]
        cw = r[j, CW_LIMIT]
        ccw = r[j, CCW_LIMIT]
        goal = r[j, GOAL]
        goal = cw if cw > goal else goal
        goal = ccw if ccw < goal else goal
        err = goal - position
        torque = r[j, TORQUE_ENABLED] != 0
        v_cmd = 0.0
        if torque:
            speed = r[j, SPEED] if r[j, SPEED] > 0 else _MAX_SPEED
            v_max = speed * POS_UNITS_PER_SPEED_UNIT
            mag = abs(err)
            if mag > p[j, _MARGIN] + 0.5:
                mag *= 12.0
                v_cmd = math.copysign(mag if mag < v_max else v_max, err)
        a = dt_s / p[j, _LAG]
        a = 1.0 if 1.0 < a else a
        v_prev = velocity = f[j, VELOCITY]
        velocity += (v_cmd - velocity) * a
        new = position + velocity * dt_s
        lo_f, hi_f = float(cw), float(ccw)
        above, below = f[j, BLOCK_ABOVE], f[j, BLOCK_BELOW]
        if not math.isnan(above) and above < hi_f:
            hi_f = above
        if not math.isnan(below) and below > lo_f:
            lo_f = below
        if new > hi_f:
            m = hi_f if hi_f < position else position
            new, velocity = (m if m > hi_f else hi_f), 0.0
        elif new < lo_f:
            m = lo_f if lo_f > position else position
            new, velocity = (m if m < lo_f else lo_f), 0.0
        f[j, POSITION] = new
        f[j, VELOCITY] = velocity
        accel = (velocity - v_prev) / dt_s
        angle = (new - p[j, _GRAVITY_ZERO]) * _RAD_PER_UNIT
        held = p[j, _PAYLOAD_LOAD] if r[j, PAYLOAD] != 0 else 0.0
        gravity = (p[j, _GRAVITY] + held) * math.cos(angle)
        speed_units = velocity / POS_UNITS_PER_SPEED_UNIT
        load = gravity + p[j, _FRICTION] * speed_units / 100.0 + 0.01 * accel + f[j, EXTRA_LOAD]
        if torque:
            load = load if load < 1023.0 else 1023.0
            load = load if load > -1023.0 else -1023.0
        else:
            load = 0.0
        f[j, LOAD] = load
        frac = abs(load) / 1023.0
        heat = p[j, _HEAT] * frac * frac + 0.002 * abs(speed_units) / 100.0
        temp = f[j, TEMPERATURE]
        f[j, TEMPERATURE] = temp + dt_s * (heat - p[j, _COOL] * (temp - ambient_c))


def _read(f, r, p, noise, taken, drawn, lo, hi, out):  # noqa: ANN001, ANN202
    """Registers 36-46 of servos ``lo .. hi-1`` into ``out[j, 1:7]`` (position, speed, load,
    voltage, temperature, moving) and the goal and moving speed into ``out[j, 7:9]`` (the
    columns of a ServoReading), three noise draws each from the servo's ring. Returns -1,
    reading nothing, when a servo has fewer than three draws left (refill, then read)."""
    ring = noise.shape[1]
    for j in range(lo, hi):
        if drawn[j] - taken[j] < 3:
            return -1
    for j in range(lo, hi):
        k = taken[j]
        n0 = noise[j, k % ring]
        n1 = noise[j, (k + 1) % ring]
        n2 = noise[j, (k + 2) % ring]
        taken[j] = k + 3
        velocity = f[j, VELOCITY]
        pos = np.int64(np.rint(f[j, POSITION] + p[j, _POS_NOISE] * n0))
        pos = 0 if pos < 0 else (1023 if pos > 1023 else pos)
        speed = np.int64(np.rint(velocity / POS_UNITS_PER_SPEED_UNIT + p[j, _SPEED_NOISE] * n1))
        speed = min(speed, 1023) if speed >= 0 else min(-speed, 1023) | _DIRECTION_BIT
        load = np.int64(np.rint(f[j, LOAD] + p[j, _LOAD_NOISE] * n2))
        load = min(load, 1023) if load >= 0 else min(-load, 1023) | _DIRECTION_BIT
        out[j, 1] = pos
        out[j, 2] = speed
        out[j, 3] = load
        out[j, 4] = np.int64(np.rint(f[j, VOLTAGE] * 10.0))
        out[j, 5] = np.int64(np.rint(f[j, TEMPERATURE]))
        out[j, 6] = 1 if abs(velocity) > 6.0 else 0
        out[j, 7] = r[j, GOAL]
        out[j, 8] = r[j, SPEED]
    return 0


# compiled by kernels() for the signatures below, each body once (the step-and-read kernel
# calls the other two); the callers pass floats and ints, the types of those signatures
_step_kernel = njit(cache=True)(_step)
_read_kernel = njit(cache=True)(_read)


def _step_read(f, r, p, dt_s, ambient_c, supply_v, noise, taken, drawn, out):  # noqa: ANN001, ANN202
    """:func:`_step` then :func:`_read` of every servo, in one call (what a step of the
    simulated rig does); returns what the read returns (-1: refill, then read again)."""
    n = f.shape[0]
    lo = n - n  # 0 as an int64, not the literal 0 (which would compile the two again)
    _step_kernel(f, r, p, dt_s, ambient_c, supply_v, lo, n)
    return _read_kernel(f, r, p, noise, taken, drawn, lo, n, out)


_step_read_kernel = njit(cache=True)(_step_read)
_STEP_SIGNATURE = (
    "void(float64[:, ::1], int64[:, ::1], float64[:, ::1], float64, float64, float64, int64, int64)"
)
_READ_SIGNATURE = (
    "int64(float64[:, ::1], int64[:, ::1], float64[:, ::1], float64[:, ::1], int64[::1],"
    " int64[::1], int64, int64, int64[:, ::1])"
)
_STEP_READ_SIGNATURE = (
    "int64(float64[:, ::1], int64[:, ::1], float64[:, ::1], float64, float64, float64,"
    " float64[:, ::1], int64[::1], int64[::1], int64[:, ::1])"
)


@functools.cache
def kernels() -> tuple[Callable[..., None], Callable[..., int], Callable[..., int]]:
    """The (step, read, step-and-read) kernels, compiled (or loaded from numba's cache) for
    the bank's argument types at the first bank made: before a loop or a bus emulator runs,
    never inside one's first step (an emulated servo that compiled there would answer
    late), and not at import (what imports the simulator's settings never pays)."""
    _step_kernel.compile(_STEP_SIGNATURE)
    _read_kernel.compile(_READ_SIGNATURE)
    _step_read_kernel.compile(_STEP_READ_SIGNATURE)
    return _step_kernel, _read_kernel, _step_read_kernel


class ServoBank:
    """The state of several simulated servos in arrays, stepped and read by compiled kernels.

    ``f`` holds the true floats (columns ``POSITION`` .. ``BLOCK_BELOW``; NaN: no obstacle),
    ``r`` the integer registers (``GOAL`` .. ``PAYLOAD``). Each servo draws its sensor noise
    from ``rng`` in blocks of :data:`NOISE_BLOCK` standard normals, a block when its last
    one runs out, so a bank of servos read in turn takes the generator's numbers in the
    order separate servos reading it would.
    """

    def __init__(
        self,
        params: Sequence[ServoParams],
        positions: Sequence[float],
        temperatures_c: Sequence[float],
        rng: np.random.Generator,
    ) -> None:
        n = len(params)
        self.rng = rng
        self.f = np.zeros((n, 8))
        self.r = np.zeros((n, 7), dtype=np.int64)
        self.p = np.array([[float(getattr(q, k)) for k in _PARAMS] for q in params])
        self.p = self.p.reshape(n, len(_PARAMS))
        for j, (q, x, t) in enumerate(zip(params, positions, temperatures_c, strict=True)):
            self.f[j, POSITION] = float(x)
            self.f[j, TEMPERATURE] = float(t)
            self.f[j, VOLTAGE] = 12.0
            self.f[j, BLOCK_ABOVE] = self.f[j, BLOCK_BELOW] = math.nan
            self.r[j, GOAL] = int(round(x))
            self.r[j, TORQUE_ENABLED] = 1
            self.r[j, CW_LIMIT] = q.cw_limit
            self.r[j, CCW_LIMIT] = q.ccw_limit
            self.r[j, TORQUE_LIMIT] = 1023
        self.noise = np.zeros((n, 2 * NOISE_BLOCK))  # a ring of two blocks per servo
        self.taken = np.zeros(n, dtype=np.int64)  # draws used, per servo
        self.drawn = np.zeros(n, dtype=np.int64)  # draws made, per servo
        # a ServoReading's columns: id, the registers read, goal, speed, no errors, ok
        self._out = np.zeros((n, 12), dtype=np.int64)
        self._out[:, 0] = [q.servo_id for q in params]
        self._out[:, 11] = 1
        self._step, self._read, self._step_read = kernels()
        self.servos = [SimServo(q, bank=self, index=j) for j, q in enumerate(params)]

    def command(self, goals: Sequence[int], speeds: Sequence[int]) -> None:
        """Goal positions and moving speeds of every servo, each clipped to 0-1023."""
        if len(goals) != len(self.r) or len(speeds) != len(self.r):
            raise ValueError(f"a goal and a speed for each of the {len(self.r)} servos")
        if min(goals) < 0 or max(goals) > 1023:
            goals = [1023 if g > 1023 else (0 if g < 0 else g) for g in goals]
        if min(speeds) < 0 or max(speeds) > 1023:
            speeds = [1023 if v > 1023 else (0 if v < 0 else v) for v in speeds]
        self.r[:, GOAL] = goals  # whole units (a fractional goal is truncated, as int() does)
        self.r[:, SPEED] = speeds

    def step(self, dt_s: float, ambient_c: float, supply_v: float = math.nan) -> None:
        """Advance every servo by ``dt_s`` (at ``supply_v`` volts, when given)."""
        self._step(
            self.f, self.r, self.p, float(dt_s), float(ambient_c), float(supply_v), 0,
            self.f.shape[0],
        )  # fmt: skip

    def step_and_read(self, dt_s: float, ambient_c: float, supply_v: float) -> np.ndarray:
        """:meth:`step` then :meth:`read` of every servo, in one compiled call."""
        short = self._step_read(
            self.f, self.r, self.p, float(dt_s), float(ambient_c), float(supply_v), self.noise,
            self.taken, self.drawn, self._out,
        )  # fmt: skip
        if short:
            return self.read()  # a servo was short of draws: nothing read yet; refill, read
        return self._out.copy()

    def read(self, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """Servos ``lo .. hi-1`` as read over the bus, (servos, 12) ints in the fields of a
        ServoReading: id, position, speed, load (with the direction bit), voltage (0.1 V),
        temperature (C), moving, goal, moving speed, error bits 0, retries 0, ok 1. A new
        array each read."""
        hi = self.f.shape[0] if hi is None else hi
        out = self._out
        while self._read(self.f, self.r, self.p, self.noise, self.taken, self.drawn, lo, hi, out):
            self._refill(lo, hi)
        return out[lo:hi].copy()

    def _refill(self, lo: int, hi: int) -> None:
        """A block of draws into the free half of the ring of each servo short of them, in
        servo order (as servos reading in turn would draw them)."""
        for j in range(lo, hi):
            if self.drawn[j] - self.taken[j] < 3:
                at = int(self.drawn[j]) % self.noise.shape[1]
                self.noise[j, at : at + NOISE_BLOCK] = self.rng.standard_normal(NOISE_BLOCK)
                self.drawn[j] += NOISE_BLOCK


def _float_field(column: int, doc: str) -> property:
    def get(self: SimServo) -> float:
        return float(self._bank.f[self._index, column])

    def set_(self: SimServo, value: float) -> None:
        self._bank.f[self._index, column] = value

    return property(get, set_, doc=doc)


def _obstacle_field(column: int, doc: str) -> property:
    def get(self: SimServo) -> float | None:
        v = float(self._bank.f[self._index, column])
        return None if math.isnan(v) else v

    def set_(self: SimServo, value: float | None) -> None:
        self._bank.f[self._index, column] = math.nan if value is None else value

    return property(get, set_, doc=doc)


def _int_field(column: int, doc: str, kind: type = int) -> property:
    def get(self: SimServo) -> int:
        return kind(int(self._bank.r[self._index, column]))

    def set_(self: SimServo, value: int) -> None:
        self._bank.r[self._index, column] = int(value)

    return property(get, set_, doc=doc)


class SimServo:
    """One simulated AX-12: a row of a :class:`ServoBank` (its own, unless ``bank`` is
    given). ``registers`` are ints as the bus would return them."""

    position = _float_field(POSITION, "position units (float, true)")
    velocity = _float_field(VELOCITY, "position units per second (true)")
    load = _float_field(LOAD, "signed load units (true)")
    temperature_c = _float_field(TEMPERATURE, "deg C (true)")
    voltage_v = _float_field(VOLTAGE, "supply volts")
    extra_load = _float_field(EXTRA_LOAD, "external load units (grip reaction, collisions)")
    block_above = _obstacle_field(BLOCK_ABOVE, "obstacle: position cannot exceed this")
    block_below = _obstacle_field(BLOCK_BELOW, "obstacle: position cannot fall below this")
    goal_position = _int_field(GOAL, "register 30, position units")
    moving_speed = _int_field(SPEED, "register 32, speed units (0: the maximum)")
    torque_enabled = _int_field(TORQUE_ENABLED, "register 24", bool)
    cw_limit = _int_field(CW_LIMIT, "register 6, position units")
    ccw_limit = _int_field(CCW_LIMIT, "register 8, position units")
    torque_limit = _int_field(TORQUE_LIMIT, "register 34")
    holding_payload = _int_field(PAYLOAD, "a ball is held (the payload's gravity load)", bool)

    def __init__(
        self,
        params: ServoParams,
        position: float = 0.0,
        temperature_c: float = 25.0,
        rng: np.random.Generator | None = None,
        bank: ServoBank | None = None,
        index: int = 0,
    ) -> None:
        self.params = params
        if bank is None:
            if rng is None:
                raise ValueError("a servo of its own needs a generator for its sensor noise")
            bank = ServoBank([params], [position], [temperature_c], rng)
            bank.servos = [self]
        self._bank = bank
        self._index = index

    def command(self, goal_position: int, moving_speed: int) -> None:
        """Write goal position (units) and moving speed (units, 1-1023) as the bus would."""
        g, v = goal_position, moving_speed
        self.goal_position = int(1023 if g > 1023 else (0 if g < 0 else g))
        self.moving_speed = int(1023 if v > 1023 else (0 if v < 0 else v))

    def step(self, dt_s: float, ambient_c: float) -> None:
        """Advance the physics by ``dt_s`` seconds."""
        b, j = self._bank, self._index
        b._step(b.f, b.r, b.p, float(dt_s), float(ambient_c), math.nan, j, j + 1)

    @property
    def moving(self) -> bool:
        """Register 46: 1 while the servo is moving (more than about 2 deg/s)."""
        return abs(self.velocity) > 6.0

    def read_state(self) -> tuple[int, int, int, int, int, int]:
        """Registers 36-46 as read over the bus: position, speed, load, voltage, temp, moving.

        Speed and load carry the AX-12 direction bit; voltage is in 0.1 V; temperature in C.
        """
        j = self._index
        pos, speed, load, volt, temp, moving = self._bank.read(j, j + 1)[0, 1:7].tolist()
        return pos, speed, load, volt, temp, moving
