"""Myoelectric control: switch detection, the switching list and linear-proportional mapping.

All of it sees only what a real controller sees: the MAV of each EMG channel every step.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..schemas import ax12
from ..schemas.catalogue import EXPERT_ORDER, JOINTS


@dataclass(frozen=True)
class ControlConfig:
    """Controller settings. MAVs in volts, velocities in rad/s, times in seconds."""

    threshold_v: float = 0.03  # MAV below this on both channels: no movement
    gain_rad_s_per_v: float = 3.0  # linear-proportional gain above threshold
    hand_open_gain: float = 250.0 / 400.0  # hand gains relative to the close gain (Sec. III-A)
    hand_close_gain: float = 1.0
    max_velocity_rad_s: float = 1.6
    switch_on_v: float = 0.09  # switch channel MAV that starts a press
    switch_off_v: float = 0.045  # and that ends it (hysteresis)
    switch_refractory_s: float = 0.25  # minimum time between two presses
    hold_speed: int = 60  # moving speed used while holding a joint still (units)


class SwitchDetector:
    """Momentary switch from the switch channel's MAV: threshold, hysteresis, refractory time."""

    def __init__(self, config: ControlConfig) -> None:
        self.config = config
        self.pressed = False
        self.last_press_s = -1e9

    def update(self, mav_v: float, t_s: float) -> int:
        """Feed one step's switch MAV at time ``t_s``; returns 1 on a new press, else 0."""
        c = self.config
        if self.pressed:
            if mav_v < c.switch_off_v:
                self.pressed = False
            return 0
        if mav_v >= c.switch_on_v and t_s - self.last_press_s >= c.switch_refractory_s:
            self.pressed = True
            self.last_press_s = t_s
            return 1
        return 0


class SwitchingList:
    """The cyclic switching list in force and the selected joint (indices into ``JOINTS``)."""

    def __init__(self, order: tuple[int, ...] | None = None, selected: int | None = None) -> None:
        self.order = (
            tuple(order) if order is not None else tuple(JOINTS.index(j) for j in EXPERT_ORDER)
        )
        self.selected = self.order[0] if selected is None else selected

    def set_order(self, order: tuple[int, ...]) -> None:
        """Put a new cyclic list in force; the selected joint does not change."""
        self.order = tuple(order)

    def advance(self) -> int:
        """One press: select the next joint after the selected one in the list."""
        i = self.order.index(self.selected)
        self.selected = self.order[(i + 1) % len(self.order)]
        return self.selected

    def presses_to(self, joint: int) -> int:
        """How many presses walk the list from the selected joint to ``joint`` (0-3)."""
        i = self.order.index(self.selected)
        return (self.order.index(joint) - i) % len(self.order)

    def in_force(self) -> tuple[int, ...]:
        """The list rotated to start at the selected joint, as the user's display shows it."""
        i = self.order.index(self.selected)
        return self.order[i:] + self.order[:i]


_HAND = JOINTS.index("hand")


def proportional_velocity(
    mav_extensor_v: float, mav_flexor_v: float, joint: int, config: ControlConfig
) -> float:
    """Linear-proportional mapping: the stronger channel above threshold drives the joint.

    Extensor drives the positive (counter-clockwise, increasing position) direction. Returns
    the commanded angular velocity of the selected joint in rad/s.
    """
    c = config
    if mav_extensor_v >= mav_flexor_v:
        drive, sign = mav_extensor_v - c.threshold_v, 1.0
    else:
        drive, sign = mav_flexor_v - c.threshold_v, -1.0
    if drive <= 0.0:
        return 0.0
    gain = c.gain_rad_s_per_v
    if joint == _HAND:
        gain *= c.hand_close_gain if sign > 0 else c.hand_open_gain
    return sign * min(gain * drive, c.max_velocity_rad_s)


def servo_command(
    velocity_rad_s: float, present_position: int, cw_limit: int, ccw_limit: int, hold_speed: int
) -> tuple[int, int]:
    """A joint velocity -> AX-12 (goal position, moving speed) in joint mode.

    Moving: aim at the limit in the direction of motion at the commanded speed. Still: hold the
    present position.
    """
    if velocity_rad_s == 0.0:
        return int(present_position), int(hold_speed)
    speed = max(1, min(ax12.MAX_SPEED_UNITS, round(abs(ax12.rad_s_to_speed(velocity_rad_s)))))
    return (ccw_limit if velocity_rad_s > 0 else cw_limit), int(speed)
