"""The simulated AX-12's physics and register reads written out in Python, one servo at a
time: the reference the compiled kernels of ``capture/sim/servo.py`` are held to (the same
values, bit for bit; ``tests/capture/sim/test_kernels.py``).
"""

from __future__ import annotations

import math

import numpy as np

from dynswitch.capture.sim.noise import NormalStream
from dynswitch.capture.sim.servo import ServoParams
from dynswitch.schemas import ax12

POS_UNITS_PER_SPEED_UNIT = ax12.RPM_PER_SPEED_UNIT * 6.0 / ax12.DEG_PER_UNIT
_MAX_SPEED = ax12.MAX_SPEED_UNITS
_RAD_PER_UNIT = ax12.RAD_PER_UNIT
_DIRECTION_BIT = ax12.DIRECTION_BIT
_cos = math.cos
_copysign = math.copysign


class ReferenceServo:
    """One simulated AX-12 as plain attributes, stepped and read in Python."""

    def __init__(
        self, params: ServoParams, position: float, temperature_c: float, rng: np.random.Generator
    ) -> None:
        self.params = params
        self.noise = NormalStream(rng)
        self.position = float(position)  # position units (float, true)
        self.velocity = 0.0  # position units per second (true)
        self.temperature_c = float(temperature_c)
        self.load = 0.0  # signed load units (true)
        self.voltage_v = 12.0
        self.goal_position = int(round(position))
        self.moving_speed = 0
        self.torque_enabled = True
        self.cw_limit = params.cw_limit
        self.ccw_limit = params.ccw_limit
        self.torque_limit = 1023
        self.block_above: float | None = None  # obstacle: position cannot exceed this
        self.block_below: float | None = None
        self.extra_load = 0.0  # external load units (grip reaction, collisions)
        self.holding_payload = False

    def command(self, goal_position: int, moving_speed: int) -> None:
        """Write goal position (units) and moving speed (units, 1-1023) as the bus would."""
        # min/max written as comparisons (the same results): four servos, every 20 ms
        g, v = goal_position, moving_speed
        self.goal_position = int(1023 if g > 1023 else (0 if g < 0 else g))
        self.moving_speed = int(1023 if v > 1023 else (0 if v < 0 else v))

    def step(self, dt_s: float, ambient_c: float) -> None:
        """Advance the physics by ``dt_s`` seconds."""
        # locals rather than attribute lookups, and min(a, b) written out as the comparison
        # it makes (b if b < a else a): four servos step every 20 ms of rig time
        p = self.params
        position = self.position
        cw, ccw = self.cw_limit, self.ccw_limit
        goal = self.goal_position
        goal = cw if cw > goal else goal
        goal = ccw if ccw < goal else goal
        err = goal - position
        if self.torque_enabled:
            speed = self.moving_speed if self.moving_speed > 0 else _MAX_SPEED
            v_max = speed * POS_UNITS_PER_SPEED_UNIT
            # the AX-12's own position loop slows the approach over its last few units
            # and does not act inside its compliance margin
            mag = abs(err)
            if mag > p.compliance_margin + 0.5:
                mag *= 12.0
                v_cmd = _copysign(mag if mag < v_max else v_max, err)
            else:
                v_cmd = 0.0
        else:
            v_cmd = 0.0
        a = dt_s / p.lag_s
        a = 1.0 if 1.0 < a else a
        v_prev = velocity = self.velocity
        velocity += (v_cmd - velocity) * a
        new = position + velocity * dt_s
        lo, hi = float(cw), float(ccw)
        above, below = self.block_above, self.block_below
        if above is not None and above < hi:
            hi = above
        if below is not None and below > lo:
            lo = below
        if new > hi:
            m = hi if hi < position else position
            new, velocity = (m if m > hi else hi), 0.0
        elif new < lo:
            m = lo if lo > position else position
            new, velocity = (m if m < lo else lo), 0.0
        self.position = new
        self.velocity = velocity
        accel = (velocity - v_prev) / dt_s
        angle = (new - p.gravity_zero) * _RAD_PER_UNIT
        gravity = (p.gravity_load + (p.payload_load if self.holding_payload else 0.0)) * _cos(angle)
        speed_units = velocity / POS_UNITS_PER_SPEED_UNIT
        load = gravity + p.friction_load * speed_units / 100.0 + 0.01 * accel + self.extra_load
        if self.torque_enabled:
            load = load if load < 1023.0 else 1023.0
            load = load if load > -1023.0 else -1023.0
        else:
            load = 0.0
        self.load = load
        frac = abs(load) / 1023.0
        heat = p.heat_c_per_s * frac * frac + 0.002 * abs(speed_units) / 100.0
        self.temperature_c += dt_s * (heat - p.cool_per_s * (self.temperature_c - ambient_c))

    @property
    def moving(self) -> bool:
        """Register 46: 1 while the servo is moving (more than about 2 deg/s)."""
        return abs(self.velocity) > 6.0

    def read_state(self) -> tuple[int, int, int, int, int, int]:
        """Registers 36-46 as read over the bus: position, speed, load, voltage, temp, moving.

        Speed and load carry the AX-12 direction bit; voltage is in 0.1 V; temperature in C.
        """
        p = self.params
        take = self.noise.take
        pos = round(self.position + p.position_noise * take())
        pos = 0 if pos < 0 else (1023 if pos > 1023 else pos)
        # ax12.encode_signed, inline: magnitude capped at 1023, bit 10 set when negative
        speed = round(self.velocity / POS_UNITS_PER_SPEED_UNIT + p.speed_noise * take())
        speed = min(speed, 1023) if speed >= 0 else min(-speed, 1023) | _DIRECTION_BIT
        load = round(self.load + p.load_noise * take())
        load = min(load, 1023) if load >= 0 else min(-load, 1023) | _DIRECTION_BIT
        volt = round(self.voltage_v * 10.0)
        temp = round(self.temperature_c)
        return pos, speed, load, volt, temp, 1 if abs(self.velocity) > 6.0 else 0
