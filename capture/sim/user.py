"""The simulated user: plans each ball of the task, drives the arm with EMG, walks the list.

The user sees what a person at the rig sees: the arm (true joint positions), whether a ball is
in the gripper, and the display of the selected joint and the switching list in force. The
user acts only through muscle activations on the three EMG channels; the controller never
learns the user's intent except through the EMG it produces.

Each decision picks the next movement from the state of the task, as in Fig. 3 of the paper:
rotate the shoulder to the ball, lower the elbow and/or flex the wrist to reach it, grip,
raise the elbow, rotate to the right compartment, release. Human variety comes from the state
(a ball that needs the wrist or not, a poor grasp that slips, a shoulder that stops short) and
from random choices (elbow or wrist first, speed, hesitations). Switching costs time per press,
calibrated to the paper's 1.09 / 1.75 / 2.21 s for 1 / 2 / 3 presses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import ax12
from ..control import ControlConfig
from . import task
from .noise import NormalStream

SHOULDER, ELBOW, WRIST, HAND = range(4)


@dataclass(frozen=True)
class UserConfig:
    """Behaviour of the simulated user. Times in seconds, speeds in position units per second."""

    switch_time_s: tuple[float, float, float] = (1.09, 1.75, 2.21)  # for 1, 2, 3 presses
    switch_time_jitter: float = 0.12  # lognormal sigma of each switching period
    pre_press_s: float = 0.40  # from the end of a movement to the first press
    post_press_s: float = 0.30  # from the last press to the start of the movement
    press_s: float = 0.14  # duration of one switch contraction
    press_activation: float = 0.55
    weak_press_chance: float = 0.03  # a press too weak for the detector
    max_speed: tuple[float, float, float, float] = (160.0, 135.0, 110.0, 150.0)
    speed_sigma: float = 0.2  # lognormal sigma of per-movement speed
    approach_gain_per_s: float = 3.5  # slows the arm near the target
    tolerance: tuple[float, float, float, float] = (10.0, 10.0, 10.0, 8.0)
    aim_sd: tuple[float, float, float, float] = (11.0, 8.0, 6.0, 3.0)
    wrist_first_chance: float = 0.15
    hesitation_chance: float = 0.06
    long_pause_chance: float = 0.08
    slip_chance: float = 0.05
    give_up_s: float = 5.0
    variability: float = 1.0


@dataclass
class Movement:
    joint: int
    target: float
    speed: float


class SimUser:
    """A person doing the box-and-blocks task through the myoelectric controller."""

    def __init__(
        self,
        config: UserConfig,
        control: ControlConfig,
        full_activation_mav_v: float,
        the_task: task.BoxAndBlocks,
        rng: np.random.Generator,
    ) -> None:
        self.cfg = config
        self.control = control
        self.full_mav = full_activation_mav_v
        self.task = the_task
        self.rng = rng
        self.normal = NormalStream(rng)
        self.phase = "pause"
        self.until_s = 0.6  # a moment to settle at the start of a trial
        self.movement: Movement | None = None
        self.press_times: list[float] = []
        self.press_end_s = -1.0
        self.start_move_s = 0.0
        self.move_started_s = 0.0
        self.wrist_first: dict[int, bool] = {}
        self.finished = False
        self.last_joint: int | None = None
        self._planned_list: tuple[int, ...] = ()  # the list (up to rotation) presses were
        self._spacing_s = 0.0  # planned on, and their spacing

    # -- decisions ----------------------------------------------------------------------
    def decide(self, pos: np.ndarray) -> Movement | None:
        """The next movement from the task state and the arm's joint positions."""
        c = self.cfg
        rng = self.rng
        t = self.task
        held = t.state.held
        s, e, w, h = pos

        def aim(joint: int, target: float) -> Movement:
            speed = c.max_speed[joint] * math.exp(c.speed_sigma * rng.standard_normal())
            return Movement(joint, target + c.aim_sd[joint] * rng.standard_normal(), speed)

        if held is not None:
            if s < task.SHOULDER_RIGHT - 25 and e < task.ELBOW_CLEARS_BARRIER + 15:
                return aim(ELBOW, task.ELBOW_RAISED)
            if abs(s - task.SHOULDER_RIGHT) > 25:
                return aim(SHOULDER, task.SHOULDER_RIGHT)
            return aim(HAND, task.HAND_OPEN)
        if h > task.HAND_OPEN + 45:
            return aim(HAND, task.HAND_OPEN)
        ball = t.next_ball()
        if ball is None:
            return None
        if abs(s - ball.shoulder) > 22:
            crossing = (s > task.SHOULDER_BARRIER) != (ball.shoulder > task.SHOULDER_BARRIER)
            if crossing and e < task.ELBOW_CLEARS_BARRIER:
                return aim(ELBOW, task.ELBOW_RAISED)
            return aim(SHOULDER, ball.shoulder)
        if ball.number not in self.wrist_first:
            self.wrist_first[ball.number] = bool(rng.random() < c.wrist_first_chance)
        need_wrist = abs(w - ball.wrist) > 24
        need_elbow = e > task.REACH_ELBOW - 8
        if need_wrist and (self.wrist_first[ball.number] or not need_elbow):
            return aim(WRIST, ball.wrist)
        if need_elbow:
            return aim(ELBOW, task.ELBOW_LOWERED)
        return aim(HAND, task.HAND_CONTACT + 18)

    # -- acting -------------------------------------------------------------------------
    def act(
        self, t_s: float, pos: np.ndarray, selected: int, in_force: tuple[int, ...]
    ) -> np.ndarray:
        """Muscle activations (extensor, flexor, switch) in [0, 1] for the coming step.

        ``pos`` holds the true joint positions (what the user sees), ``selected`` and
        ``in_force`` what the display shows.
        """
        c = self.cfg
        act = np.zeros(3)
        if self.finished:
            return act
        if self.phase == "pause":
            if t_s >= self.until_s:
                self._next(t_s, pos, selected, in_force)
        if self.phase == "switch":
            if self.press_times and t_s >= self.press_times[0]:
                self._recount_presses(t_s, in_force)
            if self.press_times and t_s >= self.press_times[0]:
                self.press_end_s = self.press_times.pop(0) + c.press_s
                self._press_strength = (
                    0.15 if self.rng.random() < c.weak_press_chance else c.press_activation
                )
            if t_s < self.press_end_s:
                act[2] = self._press_strength * (1.0 + 0.1 * self.normal.take())
            elif not self.press_times and t_s >= self.start_move_s:
                assert self.movement is not None
                if selected == self.movement.joint:
                    self.phase = "move"
                    self.move_started_s = t_s
                else:  # a press was missed: look at the display again and press on
                    self._plan_presses(t_s, selected, in_force, again=True)
        if self.phase == "move":
            act[:2] = self._drive(t_s, pos)
        return act

    def _next(self, t_s: float, pos: np.ndarray, selected: int, in_force: tuple[int, ...]) -> None:
        move = self.decide(pos)
        if move is None:
            self.finished = True
            return
        self.movement = move
        if move.joint == selected:
            self.phase = "move"
            self.move_started_s = t_s
        else:
            self._plan_presses(t_s, selected, in_force, again=False)

    def _plan_presses(
        self, t_s: float, selected: int, in_force: tuple[int, ...], again: bool
    ) -> None:
        c = self.cfg
        assert self.movement is not None
        n = in_force.index(self.movement.joint)
        total = c.switch_time_s[min(n, 3) - 1] * math.exp(
            c.switch_time_jitter * self.rng.standard_normal()
        )
        pre = c.pre_press_s * (0.5 if again else 1.0)
        spacing = max(c.press_s + 0.16, (total - pre - c.post_press_s) / n)
        self.press_times = [t_s + pre + k * spacing for k in range(n)]
        self._planned_list = _cyclic(in_force)
        self._spacing_s = spacing
        self.start_move_s = self.press_times[-1] + c.press_s + c.post_press_s
        self.phase = "switch"

    def _recount_presses(self, t_s: float, in_force: tuple[int, ...]) -> None:
        """Before each press the user glances at the display: if the list in force changed
        since the presses were planned (adaptive switching reorders it when a movement
        ends), the remaining presses are counted again on the list now shown."""
        if self.movement is None or _cyclic(in_force) == self._planned_list:
            return
        c = self.cfg
        n = in_force.index(self.movement.joint)
        self._planned_list = _cyclic(in_force)
        self.press_times = [t_s + k * self._spacing_s for k in range(n)]
        self.start_move_s = (self.press_times[-1] + c.press_s if n else t_s) + c.post_press_s

    def _drive(self, t_s: float, pos: np.ndarray) -> np.ndarray:
        c = self.cfg
        m = self.movement
        assert m is not None
        err = m.target - pos[m.joint]
        done = abs(err) < c.tolerance[m.joint]
        if m.joint == HAND and err > 0 and self.task.state.held is not None:
            done = done or self.task.state.squeeze > 12  # felt the grip
        if done or t_s - self.move_started_s > c.give_up_s:
            self._end_movement(t_s)
            return np.zeros(2)
        speed = min(m.speed, c.approach_gain_per_s * abs(err) + 25.0)  # units/s
        rad_s = speed * ax12.RAD_PER_UNIT
        gain = self.control.gain_rad_s_per_v
        if m.joint == HAND:
            gain *= self.control.hand_close_gain if err > 0 else self.control.hand_open_gain
        mav_needed = self.control.threshold_v + rad_s / gain
        a = mav_needed / self.full_mav * (1.0 + 0.06 * self.normal.take())
        out = np.array([0.01, 0.01])
        out[0 if err > 0 else 1] = a
        return out

    def _end_movement(self, t_s: float) -> None:
        c = self.cfg
        rng = self.rng
        assert self.movement is not None
        self.last_joint = self.movement.joint
        self.movement = None
        self.phase = "pause"
        pause = 0.05
        if self.task.state.held is None and self.last_joint == HAND and self.task.state.transferred:
            pause += rng.uniform(0.1, 0.8)  # between balls
            if rng.random() < c.long_pause_chance:
                pause += rng.uniform(1.5, 3.5)
        elif rng.random() < c.hesitation_chance:
            pause += rng.uniform(0.4, 1.4)
        self.until_s = t_s + pause


def _cyclic(order: tuple[int, ...]) -> tuple[int, ...]:
    """A cyclic list rotated to start at its lowest joint: equal for the same cycle."""
    if not order:
        return ()
    i = order.index(min(order))
    return tuple(order[i:] + order[:i])
